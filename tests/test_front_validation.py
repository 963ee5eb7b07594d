"""Every front refuses the same malformed actions, seeds, counts and indices
(sync_env.validation), and a refused call leaves the env as it was.

Fronts: the ParallelEnv, the AEC view, the vector env, the SB3 adapter and the
single-agent view. Cases marked ``CORE`` need the SyncCore to call the shared check
(its seed, its num_envs, its initial-state check); they are strict xfails until then.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import sync_env
from sync_env import validation
from sync_env.fronts.single_agent import SingleAgentEnv
from sync_env.fronts.vector_env import SyncVectorEnv

pytest.importorskip("stable_baselines3")
from sync_env.fronts.sb3_vec_env import SyncSB3VecEnv

CORE = pytest.mark.xfail(
    strict=True, reason="the SyncCore does not call sync_env.validation yet (seed, q/qd, a bool in a list)"
)
M, N = 3, 2  # the "rl" preset's followers and joints


@dataclass
class Front:
    """One front behind a common face: reset(seed), step(one action in the front's own
    form), the action shape it takes, and a snapshot of its state."""

    name: str
    env: Any
    shape: tuple[int, ...]
    core: Any

    def reset(self, seed: Any = None, options: dict[str, Any] | None = None) -> np.ndarray:
        if self.name == "sb3":
            self.env.seed(seed)
            if options is not None:
                self.env.set_options(options)
            return np.asarray(self.env.reset())
        if self.name == "aec":
            self.env.reset(seed=seed, options=options)
            return np.asarray(self.env.observe(self.env.agent_selection))
        obs = self.env.reset(seed=seed, options=options)[0]
        return np.stack(list(obs.values())) if isinstance(obs, dict) else np.asarray(obs)

    def step(self, action: Any) -> None:
        if self.name == "parallel":
            agents = self.env.possible_agents
            self.env.step({a: action if i == 0 else np.zeros(N) for i, a in enumerate(agents)})
        elif self.name == "aec":
            self.env.step(action)
        elif self.name == "sb3":
            self.env.step(action)
        else:
            self.env.step(action)

    def snapshot(self) -> tuple[bytes, bytes]:
        extra = self.env.agent_selection.encode() if self.name == "aec" else b""
        return self.core.state().tobytes() + extra, self.core.t.tobytes()


def make_front(name: str) -> Front:
    if name == "parallel":
        env = sync_env.parallel_env("rl")
        return Front(name, env, (N,), env.core)
    if name == "aec":
        env = sync_env.raw_env("rl")
        return Front(name, env, (N,), env.env.core)
    if name == "vector":
        env = SyncVectorEnv("rl", num_envs=4)
        return Front(name, env, (4, M, N), env.core)
    if name == "sb3":
        env = SyncSB3VecEnv("rl", num_envs=2)
        return Front(name, env, (2 * M, N), env.core)
    env = SingleAgentEnv("rl", follower=1, scripted=lambda obs: np.zeros((obs.shape[0], M, N)))
    return Front(name, env, (N,), env.core)


FRONTS = ("parallel", "aec", "vector", "sb3", "single")


def _with_a_bool(good: np.ndarray) -> list[Any]:
    out = good.tolist()
    row = out
    while isinstance(row[0], list):
        row = row[0]
    row[0] = True
    return out


BAD_ACTIONS: dict[str, Callable[[np.ndarray], Any]] = {
    "transposed": lambda g: g.T if g.ndim > 1 else g[None, :],
    "flat": lambda g: g.ravel() if g.ndim > 1 else g[:, None],
    "same count, other shape": lambda g: g.reshape(-1, 3) if g.size % 3 == 0 else g.reshape(1, -1),
    "extra axis": lambda g: g[..., None],
    "strings": lambda g: g.astype(str),
    "bools": lambda g: g.astype(bool),
    "a bool in a list": _with_a_bool,
    "complex": lambda g: g.astype(complex),
    "objects": lambda g: g.astype(object),
    "NaN": lambda g: np.where(np.arange(g.size).reshape(g.shape) == 0, np.nan, g),
    "inf": lambda g: np.where(np.arange(g.size).reshape(g.shape) == g.size - 1, -np.inf, g),
}


def _action_params() -> list[Any]:
    return [pytest.param(name, case, marks=[]) for name in FRONTS for case in sorted(BAD_ACTIONS)]


@pytest.mark.parametrize(("name", "case"), _action_params())
def test_every_front_refuses_a_malformed_action_and_can_continue(name: str, case: str) -> None:
    front = make_front(name)
    front.reset(seed=0)
    good = np.full(front.shape, 0.1)
    bad = BAD_ACTIONS[case](good)
    before = front.snapshot()
    with pytest.raises((TypeError, ValueError)):
        front.step(bad)
    assert front.snapshot() == before  # refused before anything changed
    front.step(good)  # and the env goes on with a valid action
    assert front.snapshot() != before


@pytest.mark.parametrize("name", FRONTS)
def test_every_front_takes_real_arrays_of_the_exact_shape(name: str) -> None:
    front = make_front(name)
    front.reset(seed=0)
    for good in (
        np.zeros(front.shape, np.float32),
        np.zeros(front.shape, np.int64),
        np.zeros(front.shape).tolist(),
    ):
        front.step(good)


BAD_SEEDS = (True, np.bool_(True), [1, 2], -1, 1.5, "1")


def _seed_params() -> list[Any]:
    out = []
    for name in FRONTS:
        marks: list[Any] = []
        for i, seed in enumerate(BAD_SEEDS):
            out.append(pytest.param(name, seed, marks=marks, id=f"{name}-{i}-{seed!r}"))
    return out


@pytest.mark.parametrize(("name", "seed"), _seed_params())
def test_every_front_refuses_a_seed_that_is_not_a_nonnegative_int(name: str, seed: Any) -> None:
    with pytest.raises((TypeError, ValueError), match="seed"):
        make_front(name).reset(seed=seed)


@pytest.mark.parametrize("name", FRONTS)
def test_every_front_takes_python_and_numpy_int_seeds_alike(name: str) -> None:
    front = make_front(name)
    first = front.reset(seed=3)
    for seed in (np.int64(3), np.uint32(3)):
        np.testing.assert_array_equal(front.reset(seed=seed), first)


@pytest.mark.parametrize(
    ("build", "match"),
    [
        pytest.param(lambda: SyncVectorEnv("rl", num_envs=True), "num_envs", id="vector-num_envs"),
        pytest.param(lambda: SyncSB3VecEnv("rl", num_envs=True), "num_envs", id="sb3-num_envs"),
        pytest.param(lambda: SyncSB3VecEnv("rl", num_envs=2, learned=[True]), "learned", id="sb3-learned"),
        pytest.param(
            lambda: SyncSB3VecEnv("rl", num_envs=2, learned=[0.0]), "learned", id="sb3-learned-float"
        ),
        pytest.param(
            lambda: SingleAgentEnv("rl", follower=True, scripted=lambda o: o),
            "follower",
            id="single-follower",
        ),
    ],
)
def test_counts_and_indices_are_ints_never_bools(build: Callable[[], Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        build()


def test_numpy_ints_are_counts_and_indices() -> None:
    zeros = lambda obs: np.zeros((obs.shape[0], M, N))  # noqa: E731
    env = SyncSB3VecEnv("rl", num_envs=np.int64(2), learned=[np.int32(0), np.int64(2)], scripted=zeros)
    assert env.num_envs == 4 and env.learned == (0, 2)
    assert SingleAgentEnv("rl", follower=np.int64(2), scripted=lambda o: o).follower == 2


@pytest.mark.parametrize("name", FRONTS)
def test_a_bool_initial_state_is_refused(name: str) -> None:
    front = make_front(name)
    with pytest.raises((TypeError, ValueError), match="q"):
        front.reset(seed=0, options={"q": np.ones((M, N), dtype=bool)})


# ----------------------------------------------------------------------------- the check itself


@settings(max_examples=200, deadline=None)
@given(
    shape=st.lists(st.integers(1, 4), min_size=1, max_size=3).map(tuple),
    other=st.lists(st.integers(1, 4), min_size=1, max_size=3).map(tuple),
    dtype=st.sampled_from(["float32", "float64", "int8", "uint16", "bool", "complex128", "U3", "O"]),
)
def test_real_array_takes_exactly_real_arrays_of_the_shape(
    shape: tuple[int, ...], other: tuple[int, ...], dtype: str
) -> None:
    value = np.ones(other).astype(dtype)
    real = dtype not in ("bool", "complex128", "U3", "O")
    if real and other == shape:
        out = validation.real_array(value, shape, "x", "axes", "units")
        assert out.dtype == np.float64 and out.shape == shape
    else:
        with pytest.raises((TypeError, ValueError), match="x "):
            validation.real_array(value, shape, "x", "axes", "units")


@settings(max_examples=200, deadline=None)
@given(st.one_of(st.integers(-5, 2**70), st.booleans(), st.floats(), st.text(max_size=2), st.none()))
def test_seed_value_is_none_or_a_nonnegative_int(seed: Any) -> None:
    if seed is None or (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
        assert validation.seed_value(seed) == seed
    else:
        with pytest.raises((TypeError, ValueError), match="seed"):
            validation.seed_value(seed)


@pytest.mark.parametrize("name", FRONTS)
def test_a_nan_initial_state_is_refused_as_not_finite(name: str) -> None:
    """REGRESSION: the SB3 adapter compared its sub-envs' options with NaN != NaN and
    refused the same NaN ``q`` for every follower as options that disagree."""
    front = make_front(name)
    with pytest.raises(ValueError, match=r"initial q is not finite"):
        front.reset(seed=0, options={"q": np.full((M, N), np.nan)})
    front.reset(seed=0, options={"q": np.full((M, N), 0.1)})  # and a finite one is taken


@pytest.mark.parametrize("name", FRONTS)
@pytest.mark.parametrize("options", [[1, 2], "q", 3])
def test_reset_options_that_are_not_a_dict_are_named(name: str, options: Any) -> None:
    """REGRESSION: a list failed with 'cannot convert dictionary update sequence element'."""
    with pytest.raises((TypeError, ValueError), match=r"options .*must be None"):
        make_front(name).reset(seed=0, options=options)


def test_options_value_is_none_or_a_dict() -> None:
    assert validation.options_value(None) is None
    assert validation.options_value({"q": 1}) == {"q": 1}
    with pytest.raises(TypeError, match="options must be None or a dict"):
        validation.options_value([("q", 1)])


@pytest.mark.parametrize(
    "build",
    [
        lambda d: sync_env.parallel_env("rl", obs_dtype=d),
        lambda d: SyncSB3VecEnv("rl", num_envs=1, obs_dtype=d),
        lambda d: SingleAgentEnv("rl", follower=0, scripted=lambda o: o, obs_dtype=d),
    ],
    ids=["parallel", "sb3", "single"],
)
@pytest.mark.parametrize("dtype", ["bogus", "float16", int])
def test_an_obs_dtype_other_than_float32_or_64_is_named(build: Callable[[Any], Any], dtype: Any) -> None:
    """REGRESSION: 'bogus' gave numpy's "data type 'bogus' not understood", naming no argument."""
    with pytest.raises((TypeError, ValueError), match="obs_dtype must be 'float32' or 'float64'"):
        build(dtype)


def test_the_vector_env_refuses_a_step_before_its_first_reset() -> None:
    env = sync_env.SyncVectorEnv("rl", num_envs=2)
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        env.step(np.zeros((2, 3, 2)))
    env.reset(seed=0)
    env.step(np.zeros((2, 3, 2)))  # and steps once reset
