"""CPU MuJoCo with the plain-Python reference controller: the paper's own way of running it.

Used as an oracle (same model, same initial state, same controller rules, float64 physics) and
as the baseline (d) of the benchmark. Returns observations in the layout of
``Simulator.rollout`` for one trial.
"""

from __future__ import annotations

import mujoco
import numpy as np

from segwalk_mjx.control.params import ControllerParams
from segwalk_mjx.control.reference import ReferenceProfile, codes_of, controller_from_codes
from segwalk_mjx.model.builder import ModelIndex, build_model
from segwalk_mjx.sim import physical
from segwalk_mjx.sim.config import SimConfig
from segwalk_mjx.terrain import generators as terrain


class CpuReferenceRunner:
    """One CPU MuJoCo model of ``cfg.robot``; ``run`` simulates one trial."""

    def __init__(self, cfg: SimConfig):
        self.cfg = cfg
        if cfg.per_trial_physics:
            physical.check_base_robot(cfg.robot)
        self.model = build_model(cfg.robot)
        self.index = ModelIndex.from_model(self.model, cfg.robot.n_segments)
        self.data = mujoco.MjData(self.model)
        self.physical_index = physical.PhysicalIndex.from_model(self.model, cfg.robot.n_segments)
        self._physical_base = {k: getattr(self.model, k).copy() for k in physical.FIELDS}

    def run(self, qpos0, fsm_codes, params: ControllerParams, heights, gravity_z: float, n_samples=None) -> dict:
        """Simulate one trial from ``qpos0`` and controller state ``fsm_codes``.

        Args:
            qpos0: (nq,) initial joint positions (e.g. from ``Simulator.initial_states``).
            fsm_codes: (yaw_code (N,), yaw_steps (N,), leg_code (N, 2), stance_target (N, 2)).
            params: scalar ControllerParams.
            heights: (nrow, ncol) terrain heights, m.
            gravity_z: m/s^2 (0 for floating).
        """
        cfg, m, d, idx = self.cfg, self.model, self.data, self.index
        p = ControllerParams(*[float(v) for v in params])
        m.hfield_data[:] = np.asarray(terrain.to_hfield_data(heights, cfg.robot.grid))
        m.opt.gravity[:] = (0.0, 0.0, gravity_z)
        if cfg.per_trial_physics:  # as the MJX rollout does
            physical.write_cpu_model(m, self._physical_base, p, self.physical_index)
        else:
            physical.check_params_match_robot(p, cfg.robot)
        mujoco.mj_resetData(m, d)
        d.qpos[:] = qpos0
        mujoco.mj_forward(m, d)
        ctrl = controller_from_codes(*fsm_codes, params=p, control_dt=cfg.control_dt)
        n = cfg.robot.n_segments
        profiles = [
            [ReferenceProfile(d.qpos[idx.yaw_qpos[i]])]
            + [ReferenceProfile(d.qpos[idx.roll_qpos[i, j]]) for j in range(2)]
            for i in range(n)
        ]
        n_samples = n_samples or cfg.n_samples
        n_ctrl = cfg.obs_every // cfg.control_decimation
        obs = {k: [] for k in ("seg_pos", "seg_zaxis", "foot_pos", "yaw", "roll", "contact", "yaw_code", "leg_code")}
        for _ in range(n_samples):
            for _ in range(n_ctrl):
                contact = d.sensordata[idx.touch_adr] > p.contact_threshold
                yaw_t, roll_t = ctrl.step(d.qpos[idx.yaw_qpos], d.qpos[idx.roll_qpos], contact)
                for i in range(n):
                    d.ctrl[idx.yaw_act[i]] = profiles[i][0].step(
                        yaw_t[i], p.motor_max_speed, p.motor_max_accel, cfg.control_dt
                    )
                    for j in range(2):
                        d.ctrl[idx.roll_act[i, j]] = profiles[i][1 + j].step(
                            roll_t[i][j], p.motor_max_speed, p.motor_max_accel, cfg.control_dt
                        )
                for _ in range(cfg.control_decimation):
                    mujoco.mj_step(m, d)
            yc, _, lc, _ = codes_of(ctrl)
            obs["seg_pos"].append(d.xpos[idx.seg_body].copy())
            obs["seg_zaxis"].append(d.xmat[idx.seg_body].reshape(-1, 3, 3)[:, :, 2].copy())
            obs["foot_pos"].append(d.geom_xpos[idx.foot_geom].copy())
            obs["yaw"].append(d.qpos[idx.yaw_qpos].copy())
            obs["roll"].append(d.qpos[idx.roll_qpos].copy())
            obs["contact"].append(d.sensordata[idx.touch_adr] > 0.0)
            obs["yaw_code"].append(np.array(yc, np.int8))
            obs["leg_code"].append(np.array(lc, np.int8))
        out = {k: np.stack(v) for k, v in obs.items()}
        seg = out["seg_pos"]
        out["ground_z"] = np.asarray(terrain.mean_height_under(heights, seg[..., 0], seg[..., 1], cfg.robot.grid))
        out["time"] = (np.arange(n_samples) + 1) * cfg.sample_dt
        out["diverged"] = bool(~np.isfinite(d.qpos).all())
        return out
