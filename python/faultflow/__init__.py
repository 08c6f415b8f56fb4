"""faultflow's faulty Reacher arm as a gymnasium env, and our exported policies.

    import gymnasium, faultflow
    env = gymnasium.make("faultflow/Reacher-v0", fault="rom@1", reward="v5")
    policy = faultflow.load_policy("model.json")

The physics, the fault catalog and the policies are the Rust crates' (faultflow-core,
faultflow-host), so numbers here are `faultflow eval`'s.
"""

from __future__ import annotations

import json
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _native
from ._native import EPISODE_LEN, EVAL_SEED, SHIPPED_BLOB, check_fault

__all__ = [
    "ReacherEnv",
    "ReacherVectorEnv",
    "Policy",
    "load_policy",
    "load_shipped_policy",
    "SHIPPED_BLOB",
    "check_fault",
    "PRESET_FAULTS",
    "EVAL_SEED",
    "EPISODE_LEN",
    "ENV_ID",
]

#: The fault names `faultflow env --list` shows (healthy arm, the study's text, its XMLs).
PRESET_FAULTS: list[str] = list(_native.preset_faults())

#: The id `gymnasium.make` knows once `faultflow` is imported.
ENV_ID = "faultflow/Reacher-v0"


def _observation_space() -> spaces.Box:
    return spaces.Box(-np.inf, np.inf, (10,), np.float64)


def _action_space() -> spaces.Box:
    return spaces.Box(-1.0, 1.0, (2,), np.float32)


def _seed_of(seed: int | None) -> int:
    if seed is None:
        # As gymnasium: no seed, a fresh random stream.
        return int(np.random.SeedSequence().generate_state(1, np.uint64)[0])
    return seed


def _as_f64(x: Any) -> np.ndarray:
    # Shapes and finiteness are checked (with our messages) on the Rust side.
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ValueError(f"not an array of numbers: {e}") from None


class ReacherEnv(gym.Env):
    """gymnasium's Reacher-v5 (spaces, reset distribution, `info`, 50 steps) on our arm.

    `fault` is any name of the core's grammar (`normal`, `rom@1`, `damping@0.5`,
    `rom+actuator`, `structural~20000`, `rom-xml`, `gear[0]=150`, ...). `reward="v2"` is
    the study's convention (gym Reacher-v2: the distance before the step), `"v5"`
    gymnasium's (after the step). Episodes truncate after 50 steps, as the firmware's.

    The first `reset()` without a seed returns episode 0 of `seed`'s stream, so episode k
    after construction is episode k of `faultflow eval --seed SEED`.
    """

    metadata = {"render_modes": []}

    def __init__(self, fault: str = "normal", reward: str = "v2", seed: int | None = None,
                 render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError("faultflow.ReacherEnv does not render (render_mode must be None)")
        self._arm = _native.Arm(fault, reward, _seed_of(seed))
        self.reward_convention = reward
        self.observation_space = _observation_space()
        self.action_space = _action_space()
        self.render_mode = None

    @property
    def fault(self) -> str:
        """The fault name in effect."""
        return self._arm.fault

    def set_fault(self, fault: str) -> None:
        """Switches the fault now (as the firmware sees it): state and episode continue."""
        self._arm.set_fault(fault)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"qpos", "qvel"}
        if unknown:
            raise ValueError(f"unknown reset options {sorted(unknown)} (qpos, qvel)")
        obs = self._arm.reset(seed)
        if "qpos" in options or "qvel" in options:
            qpos, qvel = self._arm.state()
            obs = self._arm.set_state(_as_f64(options.get("qpos", qpos)),
                                      _as_f64(options.get("qvel", qvel)))
        return obs, {}

    def step(self, action):
        obs, reward, dist, ctrl, done = self._arm.step(_as_f64(action))
        return obs, reward, False, done, {"reward_dist": dist, "reward_ctrl": ctrl}

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(qpos, qvel) in MuJoCo's order: joint0, joint1, target x, target y."""
        return self._arm.state()

    def set_state(self, qpos, qvel) -> np.ndarray:
        """Starts an episode from this state (as MuJoCo's `set_state`); returns the obs."""
        return self._arm.set_state(_as_f64(qpos), _as_f64(qvel))

    def params(self) -> dict:
        """The arm's parameters now (`faultflow env NAME --json`'s `params`)."""
        return json.loads(self._arm.params_json())


class ReacherVectorEnv(VectorEnv):
    """N arms stepped in Rust in one call, with gymnasium's next-step autoreset.

    Sub-env i uses the stream of `seed + i` (as `SyncVectorEnv.reset(seed=seed)` seeds
    its sub-envs), so it steps exactly as a SyncVectorEnv of `ReacherEnv`s.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int, fault: str = "normal", reward: str = "v2",
                 seed: int | None = None, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError("faultflow.ReacherVectorEnv does not render (render_mode must be None)")
        self._arms = _native.Arms(num_envs, fault, reward, _seed_of(seed))
        self.num_envs = num_envs
        self.reward_convention = reward
        self.single_observation_space = _observation_space()
        self.single_action_space = _action_space()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.render_mode = None

    def set_fault(self, fault: str) -> None:
        """Switches the fault of every arm now; states and episodes continue."""
        self._arms.set_fault(fault)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}")
        return self._arms.reset(seed), {}

    def step(self, actions):
        obs, reward, dist, ctrl, trunc, stepped = self._arms.step(_as_f64(actions))
        # As SyncVectorEnv merges per-env infos: a value and a mask per key, the mask false
        # where the sub-env was reset (its info is reset's, empty).
        info = {}
        if stepped.any():
            info = {"reward_dist": dist, "_reward_dist": stepped,
                    "reward_ctrl": ctrl, "_reward_ctrl": stepped.copy()}
        return obs, reward, np.zeros(self.num_envs, dtype=bool), trunc, info


class Policy:
    """One of our exported models as `policy(obs) -> action` (float32, shape (2,)).

    CFlowNet blobs (`*.ffpb`) read out the flow as `faultflow eval` does (argmax over the
    blob's evaluation candidates, drawn from `seed`; the step within the 50-step episode
    counted from the first call); RL actors (`model.json`) are deterministic.
    """

    def __init__(self, path: str, seed: int = EVAL_SEED, readout: str = "argmax",
                 candidates: int | None = None):
        self._p = _native.Policy(str(path), seed, readout, candidates)

    @classmethod
    def shipped(cls, seed: int = EVAL_SEED, readout: str = "argmax",
                candidates: int | None = None) -> "Policy":
        """The shipped device blob, built into the package (see `load_shipped_policy`)."""
        p = cls.__new__(cls)
        p._p = _native.Policy.shipped(seed, readout, candidates)
        return p

    @property
    def kind(self) -> str:
        """"cflownet" or "actor"."""
        return self._p.kind

    def __call__(self, obs) -> np.ndarray:
        return self._p.act(_as_f64(obs))


def load_policy(path, seed: int = EVAL_SEED, readout: str = "argmax",
                candidates: int | None = None) -> Policy:
    """Loads a CFlowNet blob (`*.ffpb`) or an RL actor (`model.json`)."""
    return Policy(path, seed, readout, candidates)


def load_shipped_policy(seed: int = EVAL_SEED, readout: str = "argmax",
                        candidates: int | None = None) -> Policy:
    """The shipped device blob (`firmware-sim/blobs/` + `SHIPPED_BLOB`), built into the
    package: the same policy as `load_policy` on that file, from any folder."""
    return Policy.shipped(seed, readout, candidates)


def _make_vector(num_envs: int = 1, max_episode_steps: int | None = None,
                 **kwargs) -> ReacherVectorEnv:
    # gymnasium.make_vec passes the spec's time limit; ours is built in (the firmware's).
    if max_episode_steps not in (None, EPISODE_LEN):
        raise ValueError(f"episodes are {EPISODE_LEN} steps (max_episode_steps={max_episode_steps})")
    return ReacherVectorEnv(num_envs, **kwargs)


def register_envs() -> None:
    """Registers `faultflow/Reacher-v0` (done on import; again is harmless)."""
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="faultflow:ReacherEnv",
        vector_entry_point="faultflow:_make_vector",
        max_episode_steps=EPISODE_LEN,
    )


register_envs()
