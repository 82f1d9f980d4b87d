"""Every option of `softtrack` has help text, and fixed-choice options show their choices (fast: no simulation)."""

from __future__ import annotations

import dataclasses
import re
import typing

import pytest
from tyro._docstrings import get_field_docstring

from softtrack import cli


def _unwrap(tp):
    """The type inside ``Annotated[...]`` (tyro's markers are not part of the config)."""
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    return tp


def _subcommands(tp) -> list[type]:
    """The config dataclasses of a subcommand union (``ProbeKinds``), or [] for any other type."""
    tp = _unwrap(tp)
    if typing.get_origin(tp) is not typing.Union:
        return []
    members = [_unwrap(a) for a in typing.get_args(tp)]
    return members if all(dataclasses.is_dataclass(m) for m in members) else []


def _nested(fld: dataclasses.Field):
    """The dataclass instance a field defaults to (a nested config), or None for a leaf option."""
    if fld.default is not dataclasses.MISSING:
        value = fld.default
    elif fld.default_factory is not dataclasses.MISSING:
        value = fld.default_factory()
    else:
        return None
    return value if dataclasses.is_dataclass(value) and not isinstance(value, type) else None


def command_configs() -> list[type]:
    """Each command's config dataclass: the handlers' keys and the probe kinds."""
    roots = list(cli.HANDLERS) + [_unwrap(t) for t in typing.get_args(cli.ProbeKinds)]
    assert len(roots) > len(cli.HANDLERS), "no probe configs found in cli.ProbeKinds"
    return roots


def fields_without_help() -> list[str]:
    """``Class.field`` of every leaf option, reached from any command, that has no docstring."""
    missing, seen = [], set()

    def walk(cls: type) -> None:
        if cls in seen:
            return
        seen.add(cls)
        hints = typing.get_type_hints(cls, include_extras=True)
        for fld in dataclasses.fields(cls):
            nested = _nested(fld)
            subs = _subcommands(hints.get(fld.name, fld.type))
            if nested is not None:
                walk(type(nested))
            elif subs:  # a subcommand field: its configs' options are the options
                for sub in subs:
                    walk(sub)
            elif not (get_field_docstring(cls, fld.name, ()) or "").strip():
                missing.append(f"{cls.__module__}.{cls.__qualname__}.{fld.name}")

    for root in command_configs():
        walk(root)
    assert len(seen) > len(command_configs()), "the walk found no nested configs"
    return sorted(set(missing))


def test_every_option_has_help_text():
    missing = fields_without_help()
    assert not missing, f"{len(missing)} option(s) without help (add a docstring after the field):\n" + "\n".join(missing)


@pytest.fixture
def train_help(capsys, monkeypatch) -> str:
    monkeypatch.setenv("COLUMNS", "80")  # one column of option groups (a wide terminal gets several side by side)
    with pytest.raises(SystemExit) as e:
        cli.main(["train", "--help"])
    assert e.value.code in (0, None)
    out = capsys.readouterr().out
    assert "--mpm.solver" in out, out[-2000:]
    return out


def _option_lines(text: str, prefix: str) -> dict[str, str]:
    """Option name -> what follows it on its line (its metavar), for the options starting with ``prefix``; box
    borders removed, and a choice list wrapped over several lines joined again."""
    lines = [line.strip().strip("│|").strip() for line in text.splitlines()]
    out = {}
    for i, line in enumerate(lines):
        m = re.match(rf"({re.escape(prefix)}[\w.-]+)(.*)", line)
        if m:
            rest = m.group(2).strip()
            for more in lines[i + 1:]:
                if rest.count("{") <= rest.count("}"):
                    break
                rest += more
            out[m.group(1)] = rest
    return out


def test_mpm_string_options_show_their_choices(train_help):
    opts = _option_lines(train_help, "--mpm.")
    for name, choices in {"--mpm.solver": ("auto", "gs", "jacobi", "cg", "gmres"),
                          "--mpm.warmstart-mode": ("none", "auto", "particles", "grid", "smoothed"),
                          "--mpm.transfer-scheme": ("apic", "pic"), "--mpm.integration-scheme": ("pic", "gimp"),
                          "--mpm.strain-basis": ("P0", "Q1"), "--mpm.velocity-basis": ("Q1", "B2", "B3"),
                          "--mpm.collider-basis": ("Q1", "S2"), "--mpm.collider-velocity-mode": ("forward", "backward"),
                          "--mpm.grid-type": ("sparse", "dense", "fixed")}.items():
        assert name in opts, f"{name} not in train --help"
        m = re.match(r"\{([^}]*)\}", opts[name])
        assert m, f"{name} shows no choices: {name} {opts[name]}"
        assert set(choices) <= set(m.group(1).split(",")), f"{name} {opts[name]}"
    bare = [f"{n} {rest}" for n, rest in opts.items() if re.search(r"\bSTR\b", rest)]
    assert not bare, "options showing the bare metavar STR instead of their choices:\n" + "\n".join(bare)


def test_the_family_choices_are_the_terrain_families():
    import typing

    from softtrack.terrain.families import FAMILIES, Family

    assert set(typing.get_args(Family)) == set(FAMILIES)
