"""Static settings of a rollout (``SimConfig``), free of JAX so that the sweep schema can use them."""

from __future__ import annotations

import dataclasses

from segwalk_mjx.model.builder import RobotConfig


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static settings of a rollout (a change recompiles)."""

    robot: RobotConfig = RobotConfig()
    duration: float = 20.0  # s simulated
    control_decimation: int = 1  # physics steps per control step
    obs_every: int = 20  # physics steps per observation sample (multiple of control_decimation)
    max_speed: float = 100.0  # m/s or rad/s; any |qvel| above this counts as diverged
    heading_spread: float = 0.0  # rad, initial heading uniform in [-spread, spread]
    floating_lift: float = 0.5  # m, floating robots start this far above the ground
    drop_clearance: float = 0.003  # m, lowest foot starts this far above the terrain
    record_qpos: bool = False  # also return qpos per sample (for rendering and replay)
    # True: the physical ControllerParams fields are batched model fields, set per trial (sim/physical.py).
    # False: the model's arrays stay compiled-in constants, bit-identical to the results before
    # per-trial physics existed (batching a field changes XLA's rounding in the last bits), and
    # every trial's physical fields must equal the robot's values (checked by Simulator.launch).
    per_trial_physics: bool = False

    def __post_init__(self):
        if self.control_decimation < 1 or self.obs_every % self.control_decimation:
            raise ValueError(
                f"obs_every={self.obs_every} must be a positive multiple of "
                f"control_decimation={self.control_decimation}"
            )
        if not 0 < self.duration <= 3600:
            raise ValueError(f"duration={self.duration} s outside (0, 3600]")

    @property
    def dt(self) -> float:
        return self.robot.physics.timestep

    @property
    def control_dt(self) -> float:
        return self.dt * self.control_decimation

    @property
    def n_samples(self) -> int:
        return max(1, int(round(self.duration / (self.dt * self.obs_every))))

    @property
    def n_steps(self) -> int:
        """Physics steps per trial."""
        return self.n_samples * self.obs_every

    @property
    def sample_dt(self) -> float:
        return self.dt * self.obs_every
