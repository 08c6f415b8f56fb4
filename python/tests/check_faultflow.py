#!/usr/bin/env python3
"""Checks of the installed `faultflow` wheel that need only numpy and gymnasium (no pytest).

    python3 python/tests/check_faultflow.py [--blob FILE] [--actor model.json]

Exits 1 on the first failed check, with its message.
"""

import argparse
import os
import sys
import warnings

import gymnasium as gym
import numpy as np
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import SyncVectorEnv

import faultflow

CHECKS = []


def check(f):
    CHECKS.append(f)
    return f


def raises(fn, needle):
    try:
        fn()
    except ValueError as e:
        assert needle in str(e), f"message {str(e)!r} lacks {needle!r}"
        assert "\n" not in str(e), f"message is not one line: {str(e)!r}"
        return str(e)
    raise AssertionError(f"no ValueError (expected one with {needle!r})")


@check
def env_checker_passes_on_every_preset():
    # The infinite obs bounds warn, as for Reacher-v5 itself; anything else is an error.
    names = faultflow.PRESET_FAULTS
    assert names[:5] == ["normal", "rom", "damping", "actuator", "structural"], names
    assert "rom-xml" in names and "structural-l-xml" in names, names
    for fault in names:
        for reward in ("v2", "v5"):
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                warnings.filterwarnings("ignore", message=".*infinity.*")
                check_env(gym.make(faultflow.ENV_ID, fault=fault, reward=reward).unwrapped)
                check_env(faultflow.ReacherEnv(fault, reward=reward, seed=3), skip_render_check=True)
    return f"{len(names)} faults x 2 reward conventions"


@check
def spaces_and_episode_as_reacher_v5():
    ours = gym.make(faultflow.ENV_ID, fault="rom@1")
    theirs = gym.make("Reacher-v5") if _has_mujoco() else None
    assert ours.observation_space == gym.spaces.Box(-np.inf, np.inf, (10,), np.float64)
    assert ours.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    if theirs is not None:
        assert ours.observation_space == theirs.observation_space
        assert ours.action_space == theirs.action_space
    o, info = ours.reset(seed=0)
    assert o.dtype == np.float64 and o.shape == (10,) and info == {}
    for t in range(1, 51):
        o, r, term, trunc, info = ours.step(ours.action_space.sample())
        assert set(info) == {"reward_dist", "reward_ctrl"}, info
        assert abs(r - info["reward_dist"] - info["reward_ctrl"]) < 1e-15
        assert not term and trunc == (t == 50), (t, trunc)
    # The reset distribution of gymnasium: joints U(±0.1), target in the 0.2 disc.
    e = faultflow.ReacherEnv(seed=1)
    for _ in range(500):
        e.reset()
        q, v = e.state()
        assert max(abs(q[:2])) <= 0.1 and np.hypot(q[2], q[3]) < 0.2, q
        assert max(abs(v[:2])) <= 0.005 and not v[2:].any(), v


@check
def same_seed_same_numbers_and_the_eval_stream():
    def run(env, seed=None):
        out = [env.reset(seed=seed)[0]]
        rng = np.random.default_rng(5)
        for _ in range(60):
            o, r, _, trunc, _ = env.step(rng.uniform(-1, 1, 2))
            out.append(np.append(o, r))
            if trunc:
                out.append(env.reset()[0])
        return np.concatenate(out)

    a = run(faultflow.ReacherEnv("damping@0.5", seed=11))
    b = run(faultflow.ReacherEnv("damping@0.5", seed=11))
    c = run(faultflow.ReacherEnv("damping@0.5", seed=99), seed=11)
    d = run(faultflow.ReacherEnv("damping@0.5", seed=12))
    assert np.array_equal(a, b) and np.array_equal(a, c), "same seed, other numbers"
    assert not np.array_equal(a, d), "another seed, same numbers"


@check
def fault_switch_mid_episode():
    base, hurt = faultflow.ReacherEnv("normal", seed=4), faultflow.ReacherEnv("normal", seed=4)
    base.reset(), hurt.reset()
    acts = np.random.default_rng(2).uniform(-1, 1, (50, 2))
    for t, a in enumerate(acts):
        if t == 20:
            hurt.set_fault("actuator-xml")
            assert hurt.fault == "actuator-xml" and hurt.params()["gear"] == [50.0, 50.0]
            assert np.array_equal(base.state()[0], hurt.state()[0]), "switch moved the arm"
        ob, _, _, _, _ = base.step(a)
        oh, _, _, _, _ = hurt.step(a)
        assert np.array_equal(ob, oh) == (t < 20), t
    # A ramp starts at the switch: severity 0 there, so the first step is the healthy arm's.
    e = faultflow.ReacherEnv("normal", seed=0)
    e.reset()
    e.set_fault("gear=0~1000")
    assert e.params()["gear"] == [200.0, 200.0]
    e.step([1, 1])
    e.step([1, 1])
    assert e.params()["gear"][0] < 200.0, e.params()


@check
def bad_arguments_raise_value_error():
    e = faultflow.ReacherEnv(seed=0)
    e.reset()
    raises(lambda: faultflow.ReacherEnv("broken"), 'invalid env "broken": unknown fault')
    raises(lambda: faultflow.ReacherEnv("rom@7"), "severity must be between 0 and")
    raises(lambda: faultflow.ReacherEnv(reward="v3"), 'reward must be "v2"')
    raises(lambda: gym.make(faultflow.ENV_ID, fault="gear[0]=x"), "gear[0]=x")
    raises(lambda: e.set_fault("nonsense"), "unknown fault")
    assert e.fault == "normal"
    raises(lambda: e.step(np.zeros(3)), "action must have shape (2,), got (3,)")
    raises(lambda: e.step([[0, 0]]), "action must have shape (2,), got (1, 2)")
    raises(lambda: e.step([np.nan, 0]), "action holds NaN")
    raises(lambda: e.step([0, np.inf]), "action holds NaN")
    raises(lambda: e.step("ab"), "not an array of numbers")
    raises(lambda: e.set_state(np.zeros(3), np.zeros(4)), "qpos must have shape (4,)")
    raises(lambda: e.reset(options={"qpso": 1}), "unknown reset options")
    raises(lambda: faultflow.load_policy("no/such/model.json"), "cannot read")
    raises(lambda: faultflow.ReacherVectorEnv(0), "num_envs must be positive")
    v = faultflow.ReacherVectorEnv(3, seed=0)
    v.reset()
    raises(lambda: v.step(np.zeros((2, 2))), "actions must have shape (3, 2), got (2, 2)")
    # The env still works after every refusal, and an over episode says so.
    for _ in range(50):
        e.step([0.0, 0.0])
    raises(lambda: e.step([0.0, 0.0]), "episode is over; call reset")
    e.reset()
    e.step([0.1, 0.1])


@check
def vector_env_steps_as_sync_vector_env():
    n, seed = 5, 21
    ours = gym.make_vec(faultflow.ENV_ID, num_envs=n, vectorization_mode="vector_entry_point",
                        fault="rom-xml", reward="v5")
    assert isinstance(ours.unwrapped, faultflow.ReacherVectorEnv)
    ref = SyncVectorEnv([lambda: faultflow.ReacherEnv("rom-xml", reward="v5")] * n)
    assert ours.single_observation_space == ref.single_observation_space
    assert ours.single_action_space == ref.single_action_space
    assert ours.observation_space == ref.observation_space
    assert ours.action_space == ref.action_space
    assert ours.metadata["autoreset_mode"] == ref.metadata["autoreset_mode"]
    o1, i1 = ours.reset(seed=seed)
    o2, i2 = ref.reset(seed=seed)
    assert np.array_equal(o1, o2) and i1 == i2 == {}
    rng = np.random.default_rng(0)
    resets = 0
    for t in range(130):  # crosses two episode ends: next-step autoreset
        a = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        if t == 70:
            ours.unwrapped.set_fault("damping-xml")
            for e in ref.envs:
                e.unwrapped.set_fault("damping-xml")
        r1, r2 = ours.step(a), ref.step(a)
        for x, y in zip(r1[:4], r2[:4]):
            assert np.array_equal(x, y) and x.dtype == y.dtype, (t, x, y)
        assert r1[4].keys() == r2[4].keys(), (r1[4].keys(), r2[4].keys())
        for k in r1[4]:
            assert np.array_equal(r1[4][k], r2[4][k]), (t, k)
        # (Sub-envs run in lockstep, so a reset step has no info at all, as SyncVectorEnv's.)
        resets += int((~r1[4]["_reward_dist"]).sum()) if r1[4] else n
    assert resets == 2 * n, resets


@check
def policies_load_and_act():
    a = _args()
    if a.blob is None and a.actor is None:
        return "skipped: no --blob/--actor"
    out = []
    for path, kind in ((a.blob, "cflownet"), (a.actor, "actor")):
        if path is None:
            continue
        p = faultflow.load_policy(path)
        assert p.kind == kind
        env = faultflow.ReacherEnv("normal", seed=faultflow.EVAL_SEED)
        obs, _ = env.reset()
        act = p(obs)
        assert act.dtype == np.float32 and act.shape == (2,) and np.all(abs(act) <= 1), act
        raises(lambda: p(obs[:9]), "observation must have shape (10,), got (9,)")
        raises(lambda: p(np.full(10, np.nan)), "observation holds NaN")
        # Same seed, same actions (CFlowNets draw candidates).
        q = faultflow.load_policy(path)
        assert np.array_equal(act, q(obs))
        out.append(kind)
    raises(lambda: faultflow.load_policy(a.blob or a.actor, readout="max"), "readout must be")
    # The built-in shipped blob is the file's policy, action for action, from any folder.
    if a.blob is not None and os.path.basename(a.blob) == faultflow.SHIPPED_BLOB:
        s, f = faultflow.load_shipped_policy(), faultflow.load_policy(a.blob)
        assert s.kind == "cflownet"
        env = faultflow.ReacherEnv("rom@1", seed=faultflow.EVAL_SEED)
        obs, _ = env.reset()
        for _ in range(50):
            act = s(obs)
            assert np.array_equal(act, f(obs)), (act, f(obs))
            obs, *_ = env.step(act)
        raises(lambda: faultflow.load_shipped_policy(readout="max"), "readout must be")
        out.append("shipped")
    # Damaged files: our loaders' messages, never a crash.
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        for path in (a.blob, a.actor):
            if path is None:
                continue
            data = bytearray(open(path, "rb").read())
            for name, bad in (("flipped", data[:40] + bytes([data[40] ^ 0xFF]) + data[41:]),
                              ("cut", data[: len(data) // 2]), ("empty", b"")):
                f = os.path.join(d, name + os.path.basename(path))
                with open(f, "wb") as fh:
                    fh.write(bad)
                raises(lambda: faultflow.load_policy(f), os.path.basename(f))
    return ", ".join(out)


def _has_mujoco():
    try:
        import mujoco  # noqa: F401
        return True
    except ImportError:
        return False


_ARGS = None


def _args():
    global _ARGS
    if _ARGS is None:
        p = argparse.ArgumentParser(description=__doc__)
        p.add_argument("--blob", default=None, help="a CFlowNet blob (*.ffpb)")
        p.add_argument("--actor", default=None, help="an exported actor (model.json)")
        _ARGS = p.parse_args()
    return _ARGS


def main():
    _args()
    for f in CHECKS:
        try:
            note = f()
        except Exception as e:  # noqa: BLE001 (any failure is reported the same way)
            print(f"FAIL {f.__name__}: {type(e).__name__}: {e}")
            return 1
        print(f"ok   {f.__name__}" + (f" ({note})" if note else ""))
    print(f"{len(CHECKS)} checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
