"""Probe beds sized to the probe (the bed option), with particle counts and time per tick recorded."""

import numpy as np
import pytest

from conftest import run_main
from softtrack.probes.force_depth import ForceDepthConfig, run_case
from softtrack.probes.guided import ProbeBed
from softtrack.soil.mpm import cpu_profile


def _case(bed: ProbeBed) -> dict:
    cfg = ForceDepthConfig(materials=("sand",), depths=(0.06,), speeds_mps=(0.2,), mpm=cpu_profile(0.08),
                           drag_depths_fraction=(),
                           bed=bed)
    return run_case(cfg, "sand", 0.06)


@pytest.mark.long
def test_a_wider_bed_has_more_particles_and_both_record_their_cost():
    small, wide = _case(ProbeBed()), _case(ProbeBed(x=(-0.41, 0.49), y=(-0.40, 0.40)))
    assert small["bed_m"] == {"x": [-0.21, 0.29], "y": [-0.2, 0.2]}
    # the particle grid covers the bed: 1.8x the length and 2x the width give ~3.6x the particles
    ratio = wide["particles"] / small["particles"]
    assert 2.5 < ratio < 4.5, (small["particles"], wide["particles"])
    for c in (small, wide):
        v = c["vertical"][0]
        assert v["ticks"] == len(v["force_z_n"]) and v["ms_per_tick"] > 0
        assert v["finite"] and np.isfinite(v["force_z_n"]).all()


def test_a_bed_that_does_not_surround_the_sole_is_refused(tmp_path, capsys):
    code, _, err = run_main(capsys, "probe", "force-depth", "--bed.x", "0.1", "0.3", "--out", str(tmp_path / "x"))
    assert code == 2 and "--bed.x" in err, err[-500:]
    assert not (tmp_path / "x").exists()
