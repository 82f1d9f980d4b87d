"""Run a `softtrack export` file on the G1 in plain MuJoCo: no softtrack code, only mujoco, onnxruntime, numpy.

    python examples/deploy_onnx_mujoco.py --onnx policy.onnx --mjcf g1_29dof.xml --clip clip.npz

Everything the robot side needs comes from the file's metadata and the clip (BeyondMimic / holosoma npz: fps,
joint_pos, joint_vel, body_names, body_pos_w, body_quat_w, body_lin_vel_w, body_ang_vel_w): the joints and drives
(dof_names, kp, kd, effort_limit, default_dof_angles; the graph applies action_scale), the observation layout
(obs_layout, control_dt), and `robot_side`, what softtrack's host sets that the MJCF does not: the physics tick
and integrator, the joint friction, the floor geom the MJCF's contact pairs name, the PD drives inside every tick.
`terminations` gives the evaluation's failure rule, which this loop applies. Runs the clip from its first frame
to its end (or --seconds) and stops at a failure. Prints one JSON line: steps run, the failure (time and
criterion, or null), lowest pelvis height, largest pelvis distance from the reference, largest pelvis height and
orientation errors, mean joint-angle error, and the pelvis position RMSE against the reference (evaluation's root
RMSE).
"""

from __future__ import annotations

import argparse
import json

import mujoco
import numpy as np
import onnxruntime as ort


def rot(q):
    """3x3 rotation of a wxyz quaternion."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--onnx", required=True)
    ap.add_argument("--mjcf", required=True, help="the G1 29-DoF MJCF (holosoma's g1_29dof.xml)")
    ap.add_argument("--clip", required=True, help="reference motion npz")
    ap.add_argument("--seconds", type=float, default=None, help="robot-seconds to run (default: to the clip's end)")
    args = ap.parse_args()

    sess = ort.InferenceSession(args.onnx, providers=["CPUExecutionProvider"])
    md = {}
    for k, v in sess.get_modelmeta().custom_metadata_map.items():
        try:
            md[k] = json.loads(v)
        except json.JSONDecodeError:
            md[k] = v  # plain text (the URDF, a run path)
    names = md["dof_names"]
    kp, kd, effort = (np.array(md[k]) for k in ("kp", "kd", "effort_limit"))
    default = np.array(md["default_dof_angles"])  # the graph applies action_scale itself (joint_pos_target)
    lay = {k: slice(*v) for k, v in md["obs_layout"].items()}
    hist_size = sum(d for _, d in md["history_layout"]["terms"]) * md["history_layout"]["length"]
    dt_control = float(md["control_dt"])
    side, term = md["robot_side"], md["terminations"]
    ticks = int(side["decimation"])

    spec = mujoco.MjSpec.from_file(args.mjcf)
    spec.option.timestep = float(side["physics_dt"])
    spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{side['integrator'].upper()}")
    fl = side["floor"]
    floor = spec.worldbody.add_geom()
    floor.name, floor.type, floor.size, floor.friction = fl["name"], mujoco.mjtGeom.mjGEOM_PLANE, fl["size"], fl["friction"]
    floor.pos = [0.0, 0.0, fl["z"]]
    m = spec.compile()
    for i, n in enumerate(names):  # motors -> PD drives evaluated inside every tick
        a = m.actuator(n).id
        m.actuator_gaintype[a] = mujoco.mjtGain.mjGAIN_FIXED
        m.actuator_gainprm[a, :] = 0
        m.actuator_gainprm[a, 0] = kp[i]
        m.actuator_biastype[a] = mujoco.mjtBias.mjBIAS_AFFINE
        m.actuator_biasprm[a, :] = 0
        m.actuator_biasprm[a, 1], m.actuator_biasprm[a, 2] = -kp[i], -kd[i]
        m.actuator_ctrllimited[a], m.actuator_forcelimited[a] = 0, 1
        m.actuator_forcerange[a] = (-effort[i], effort[i])
    m.dof_frictionloss[6:] = float(side["joint_frictionloss"])
    d = mujoco.MjData(m)
    qa = np.array([m.jnt_qposadr[m.joint(n).id] for n in names])
    va = np.array([m.jnt_dofadr[m.joint(n).id] for n in names])
    act = np.array([m.actuator(n).id for n in names])
    torso = m.body("torso_link").id

    clip = np.load(args.clip)
    bodies = [str(b) for b in clip["body_names"]]
    pel, tor = bodies.index("pelvis"), bodies.index("torso_link")
    jp, jv = clip["joint_pos"], clip["joint_vel"]
    bp, bq, bv, bw = clip["body_pos_w"], clip["body_quat_w"], clip["body_lin_vel_w"], clip["body_ang_vel_w"]
    # start at the reference's first frame
    d.qpos[0:3], d.qpos[3:7], d.qpos[qa] = bp[0, pel], bq[0, pel], jp[0]
    d.qvel[0:3], d.qvel[3:6], d.qvel[va] = bv[0, pel], rot(bq[0, pel]).T @ bw[0, pel], jv[0]
    mujoco.mj_forward(m, d)

    obs = np.zeros((1, 154), np.float32)
    history = np.zeros((1, hist_size), np.float32)
    prev = np.zeros(29)
    steps = len(jp) - 1 if args.seconds is None else min(int(round(args.seconds / dt_control)), len(jp) - 1)
    low, far, dz, dori, jerr, sq = np.inf, 0.0, 0.0, 0.0, [], []
    failure, over_s = None, 0.0
    run = 0
    for k in range(steps):
        R = rot(d.qpos[3:7])
        obs[0, lay["actions"]] = np.clip(prev, -100, 100)
        obs[0, lay["base_ang_vel"]] = d.qvel[3:6]  # the free joint's angular velocity is in the pelvis frame
        obs[0, lay["dof_pos"]] = d.qpos[qa] - default
        obs[0, lay["dof_vel"]] = d.qvel[va]
        obs[0, lay["motion_command"]] = np.concatenate([jp[k], jv[k]])
        rel = d.xmat[torso].reshape(3, 3).T @ rot(bq[k, tor])
        obs[0, lay["motion_ref_ori_b"]] = rel[:, :2].reshape(6)
        feeds = {"obs": obs, "projected_gravity": (R.T @ [0, 0, -1.0])[None].astype(np.float32),
                 "base_quat_w": d.qpos[None, 3:7].astype(np.float32), "base_lin_vel_w": d.qvel[None, 0:3].astype(np.float32),
                 "anchor_pos_error_w": (bp[k, pel] - d.qpos[0:3])[None].astype(np.float32),
                 "ref_anchor_lin_vel_w": bv[k, pel][None].astype(np.float32), "history": history,
                 "reset": np.array([[1.0 if k == 0 else 0.0]], np.float32)}
        actions, target, history = sess.run(["actions", "joint_pos_target", "history_out"], feeds)
        prev = actions[0].astype(float)
        d.ctrl[act] = target[0]
        for _ in range(ticks):  # mj_step2 then mj_step1 (robot_side "tick"): the kinematics read next are current
            mujoco.mj_step2(m, d)
            mujoco.mj_step1(m, d)
        run = k + 1
        age = run * dt_control
        low = min(low, float(d.qpos[2]))
        far = max(far, float(np.linalg.norm(bp[k + 1, pel] - d.qpos[0:3])))
        sq.append(float(np.sum((bp[k + 1, pel] - d.qpos[0:3]) ** 2)))
        err_z = abs(float(bp[k + 1, pel, 2] - d.qpos[2]))
        dz = max(dz, err_z)
        q = d.qpos[3:7] / np.linalg.norm(d.qpos[3:7])
        ori = 2 * np.arccos(min(1.0, abs(float(q @ bq[k + 1, pel]) / np.linalg.norm(bq[k + 1, pel]))))
        dori = max(dori, ori)
        jerr.append(float(np.abs(d.qpos[qa] - jp[k + 1]).mean()))
        # the evaluation's failure rule (metadata `terminations`)
        if age > term["anchor_height_grace_s"] + 1e-9 and err_z > term["anchor_height_threshold_m"]:
            over_s += dt_control
        else:
            over_s = 0.0
        if over_s >= term["anchor_height_sustain_s"] - 1e-9 or not err_z <= term["anchor_height_immediate_m"]:
            failure = {"t_s": round(age, 3), "criterion": "anchor_pos"}
        elif not ori <= term["anchor_ori_threshold_rad"]:
            failure = {"t_s": round(age, 3), "criterion": "anchor_ori_full"}
        if failure:
            break
    print(json.dumps({"steps": run, "seconds": round(run * dt_control, 3), "failure": failure,
                      "min_pelvis_height_m": round(low, 3), "max_pelvis_distance_from_reference_m": round(far, 3),
                      "max_pelvis_height_error_m": round(dz, 3), "max_pelvis_orientation_error_rad": round(dori, 3),
                      "mean_joint_error_rad": round(float(np.mean(jerr)), 4),
                      "root_rmse_m": float(np.sqrt(np.mean(sq)))}))


if __name__ == "__main__":
    main()
