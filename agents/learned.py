"""A trained stable-baselines3 model as a team policy with the controllers' interface.

:class:`LearnedPolicy` wraps a model trained by ``sync-env train`` (one network shared
by every follower: parameter sharing) so that it is called exactly like a scripted
controller: ``policy(obs (B, m, obs_dim)) -> torques (B, m, n)``, ``policy.act``,
``policy.reset``. Each follower's row of the observation goes through the same
network; its action in [−1, 1] becomes a torque through
:class:`sync_env.team_actions.TeamActions`, the same map the training env used
(plain: scaled to the torque limit; residual: added to the scripted law's torque).

stable-baselines3 (and torch) are imported only when a model is loaded.

A model folder is code: ``model.zip`` and ``vecnormalize.pkl`` are pickles, and
unpickling runs whatever they hold. So a folder is checked before anything in it is
unpickled: ``model.json`` records the size and sha256 of each file and a digest of the
settings that change what the policy does (its ``train_config``: mode, law, residual
scale, scenario, ...), :func:`seal` writes that record and :func:`verify` checks it,
naming the file that is missing or differs. ``trust=True`` loads a folder that fails
the check (or has no record) with a warning. Load only model folders you would run as code.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sync_env.agents.base import Controller, NetworkPolicy, SpecsLike, State
from sync_env.agents.residual import make_law
from sync_env.agents.rllib_policy import is_rllib_run

from sync_env.extras import require
from sync_env.team_actions import TeamActions, reset_policy

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
Members = tuple[Any, ...]  # a MixedTeam's law state: one entry per distinct member

# File names inside a run folder, written by ``sync-env train`` (baselines/train.py).
MODEL_FILE = "model.zip"
CONFIG_FILE = "model.json"
NORMALIZE_FILE = "vecnormalize.pkl"
REPLAY_FILE = "replay_buffer.pkl"  # SAC checkpoints only
INTEGRITY_KEY = "integrity"
"""model.json's record of its folder: {"files": {name: {"bytes", "sha256"}}, "digest"}."""


class ModelFolderError(ValueError):
    """A model folder whose files or settings do not match what its model.json records."""


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _record_digest(files: dict[str, Any], train_config: Any) -> str:
    """sha256 of the file record and the settings, as canonical JSON."""
    text = json.dumps({"files": files, "train_config": train_config}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def seal(folder: str | Path, train_config: dict[str, Any]) -> dict[str, Any]:
    """The integrity record of a model folder whose files are written: the size and
    sha256 of model.zip, vecnormalize.pkl (and a SAC checkpoint's replay buffer), and a
    digest over those and ``train_config``. ``sync-env train`` stores it in model.json."""
    folder = Path(folder)
    files = {
        name: {"bytes": (folder / name).stat().st_size, "sha256": _sha256(folder / name)}
        for name in (MODEL_FILE, NORMALIZE_FILE, REPLAY_FILE)
        if (folder / name).is_file()
    }
    return {"files": files, "digest": _record_digest(files, train_config)}


def verify(folder: str | Path, info: dict[str, Any], trust: bool = False) -> None:
    """Check a model folder against its model.json (``info``) before anything in it is
    unpickled; ModelFolderError (FileNotFoundError for a missing file) naming the file
    and what differs. With ``trust`` a failed check is a warning instead."""
    folder = Path(folder)
    try:
        _verify(folder, info)
    except (ModelFolderError, FileNotFoundError) as exc:
        if not trust:
            raise
        warnings.warn(f"loading {folder} although it fails its check (trust=True): {exc}", stacklevel=3)


def _verify(folder: Path, info: dict[str, Any]) -> None:
    config = folder / CONFIG_FILE
    record = info.get(INTEGRITY_KEY)
    advice = "check where the folder came from (its pickles run as code), then load it with trust=True"
    if not isinstance(record, dict) or not isinstance(record.get("files"), dict):
        raise ModelFolderError(
            f"{config} records no digests of the model files (an older sync-env train wrote it, or it "
            f"was edited): {advice} (sync-env evaluate --trust-model)"
        )
    files = record["files"]
    if record.get("digest") != _record_digest(files, info.get("train_config")):
        raise ModelFolderError(
            f"{config} was edited after training: its train_config (mode, law, residual scale, scenario, "
            f"...) or its file list no longer matches the digest recorded with them; {advice}"
        )
    for name in (MODEL_FILE, NORMALIZE_FILE):
        if name not in files:
            raise ModelFolderError(
                f"{config} records no {name}: sync-env train writes one in each model folder"
            )
    for name, entry in files.items():
        path = folder / name
        if not path.is_file():
            raise FileNotFoundError(f"{path} is missing: {config} records it ({entry.get('bytes')} bytes)")
        size = path.stat().st_size  # the cheap check first
        if size != entry.get("bytes") or _sha256(path) != entry.get("sha256"):
            raise ModelFolderError(
                f"{path} does not match the size and sha256 that {config} records for it ({size} bytes "
                f"against {entry.get('bytes')}): it was changed or replaced after training; {advice}"
            )


def _import_sb3() -> Any:
    require("rl", ["stable_baselines3", "torch"], "loading a learned policy")
    import stable_baselines3

    return stable_baselines3


class LearnedPolicy(NetworkPolicy):
    """An SB3 model acting for every follower of a team (shared parameters).

    Args:
        specs: one AgentSpec per follower (``env.agent_specs`` or ``describe_agents``).
        model: a trained SB3 model whose observation is one agent's observation and
            whose action space is [−1, 1]^n.
        residual_scale: N·m; ``None`` for a plain policy (τ = τ_max · a), a number for a
            residual one (τ = τ_law + residual_scale · a).
        law: the scripted law under the residual (a controller built from ``specs``);
            required for a residual policy, unused otherwise.
        normalizer: the VecNormalize statistics the model was trained with (an object
            with ``normalize_obs``), or None if it saw raw observations.
        info: what the run folder says about the model (configuration, budget), kept
            for :meth:`config`.
    """

    def __init__(
        self,
        specs: SpecsLike,
        model: Any,
        residual_scale: float | None = None,
        law: Controller | None = None,
        normalizer: Any = None,
        info: dict[str, Any] | None = None,
    ) -> None:
        # the network's output is used as trained: no sample-and-hold extrapolation
        # (the residual's law applies its own, as it did in training)
        super().__init__(specs, hold_compensation=False)
        space = model.observation_space
        local_dim = getattr(model.policy, "local_dim", space.shape[0])  # MAPPO: local part + state
        if local_dim != self.layout.dim:
            raise ValueError(
                f"the model's actor observes vectors of {local_dim} entries but these agents' "
                f"observations have {self.layout.dim}: it was trained on another scenario layout"
            )
        # a centralised critic's state entries: the actor multiplies them by zero
        self._critic_pad = int(space.shape[0]) - local_dim
        act = model.action_space
        if tuple(act.shape) != (self.n,) or not (np.all(act.low == -1.0) and np.all(act.high == 1.0)):
            raise ValueError(f"the model's action space must be [-1, 1]^{self.n}, got {act}")
        if residual_scale is None and law is not None:
            raise ValueError("a plain policy does not use a scripted law; pass law only with residual_scale")
        self.model = model
        self.law = law
        self.normalizer = normalizer
        self.info = dict(info or {})
        self.team = TeamActions(
            self.m, self.n, self.specs[0].torque_limit, range(self.m), law, residual_scale
        )

    @classmethod
    def load(
        cls, path: str | Path, specs: SpecsLike, law: Controller | None = None, trust: bool = False
    ) -> LearnedPolicy:
        """Load a model written by ``sync-env train``, after checking the folder against
        its model.json (:func:`verify`): nothing is unpickled before that passes.

        Args:
            path: a model folder (a run folder or ``checkpoints/step_N``) or the
                ``model.zip`` in one; ``model.json`` and ``vecnormalize.pkl`` beside it.
            specs: the agents it will drive.
            law: the residual's scripted law; by default it is rebuilt from the run's
                configuration (``law`` and ``scenario`` in ``model.json``) with
                :func:`sync_env.agents.residual.make_law`.
            trust: load a folder that fails the check, or has no record, with a warning
                (its pickles run as code: only for a folder you know).
        """
        model_path, folder = _resolve(Path(path))
        info = _read_info(folder)
        if model_path.name != MODEL_FILE:
            raise ValueError(f"{model_path}: a model file is named {MODEL_FILE} inside its model folder")
        sb3 = _import_sb3()  # the extra first: a missing install is said before any check of the folder
        verify(folder, info, trust=trust)
        train = info.get("train_config", {})
        algorithm = train.get("algorithm")
        if algorithm not in ("PPO", "SAC"):
            raise ValueError(f"{folder / CONFIG_FILE} names algorithm {algorithm!r}; expected 'PPO' or 'SAC'")
        from sync_env.agents.central_critic import load_objects  # torch is loaded by SB3 by now

        try:
            model = getattr(sb3, algorithm).load(
                str(model_path), device="cpu", custom_objects=load_objects(train)
            )
        except Exception as exc:  # a truncated zip, a foreign file: say which, not a zipfile traceback
            raise ValueError(
                f"{model_path} is not a loadable {algorithm} model ({type(exc).__name__}: {exc})"
            ) from None
        residual_scale = float(train["residual_scale"]) if train.get("mode") == "residual" else None
        if residual_scale is not None and law is None:
            law = make_law(train["law"], specs, scenario=train.get("scenario"))
        normalizer = None
        norm_path = folder / NORMALIZE_FILE
        if not norm_path.exists():  # only under trust=True (verify requires it)
            warnings.warn(f"{norm_path} is missing: the model sees raw observations", stacklevel=2)
        else:
            try:
                with open(norm_path, "rb") as fh:
                    normalizer = pickle.load(fh)  # SB3's VecNormalize, pickled without its env
            except Exception as exc:  # a truncated or foreign pickle
                raise ValueError(
                    f"{norm_path} is not readable observation statistics ({type(exc).__name__}: {exc})"
                ) from None
            if not callable(getattr(normalizer, "normalize_obs", None)):
                raise ValueError(f"{norm_path} holds a {type(normalizer).__name__}, not SB3's VecNormalize")
            _check_statistics(norm_path, normalizer, tuple(model.observation_space.shape))
        return cls(specs, model, residual_scale, law, normalizer, info)

    @property
    def mode(self) -> str:
        return self.team.mode

    def predict(self, obs: FloatArray) -> FloatArray:
        """The network's deterministic actions in [−1, 1], (B, m, n), for obs (B, m, dim)."""
        B = obs.shape[0]
        flat = obs.reshape(B * self.m, -1).astype(np.float32)
        if self._critic_pad:
            flat = np.concatenate([flat, np.zeros((flat.shape[0], self._critic_pad), np.float32)], axis=1)
        if self.normalizer is not None:
            flat = self.normalizer.normalize_obs(flat)
        action, _ = self.model.predict(flat, deterministic=True)
        return np.asarray(action, dtype=np.float64).reshape(B, self.m, self.n)

    # The network is stateless; the residual's law keeps its own state in its stateful
    # wrapper (as TeamActions calls it), reset here with this policy's envs.

    def signals(self) -> dict[str, FloatArray]:
        return {} if self.law is None else self.law.signals()

    def config(self) -> dict[str, Any]:
        out: dict[str, Any] = {"controller": type(self).__name__, "mode": self.mode}
        out.update(self.info)
        if self.law is not None:
            out["law"] = self.law.config()
        return out


def _check_statistics(path: Path, normalizer: Any, shape: tuple[int, ...]) -> None:
    """The observation statistics have the model's observation shape (size-1 statistics
    would broadcast over every entry without a word)."""
    rms = getattr(normalizer, "obs_rms", None)
    for name in ("mean", "var"):
        got = getattr(np.asarray(getattr(rms, name, None)), "shape", None)
        if got != shape:
            raise ValueError(
                f"{path} holds observation statistics of shape {got} ({name}) but the model observes "
                f"vectors of shape {shape}: it belongs to another model"
            )


def _resolve(path: Path) -> tuple[Path, Path]:
    """(model file, model folder) for a model folder (a run or one of its checkpoints)
    or a model file inside one."""
    if path.is_dir():
        model = path / MODEL_FILE
        if is_rllib_run(path):
            raise ValueError(
                f"{path} is a run of sync-env train --engine rllib: load it with "
                "sync_env.agents.rllib_policy.RLlibPolicy.load (sync-env evaluate --policy does)"
            )
        if not model.exists():
            found = sorted((path / "checkpoints").glob("step_*"))
            hint = f"; its newest checkpoint is {found[-1]}" if found else ""
            raise FileNotFoundError(f"{path} has no {MODEL_FILE} (the run has not finished){hint}")
        return model, path
    if not path.exists():
        raise FileNotFoundError(f"no model at {path}")
    return path, path.parent


def _read_info(folder: Path) -> dict[str, Any]:
    config = folder / CONFIG_FILE
    if not config.exists():
        raise FileNotFoundError(
            f"{folder} has no {CONFIG_FILE}: a learned policy needs the configuration it was "
            "trained with, which sync-env train writes beside every model"
        )
    return read_train_json(config, "model configuration")


def read_train_json(path: Path, what: str) -> dict[str, Any]:
    """A JSON file written by ``sync-env train`` (model.json, config.json): a dict with a
    "train_config"; ValueError naming the file (as ``what``) if it is not one."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path} is not a readable {what} ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("train_config"), dict):
        raise ValueError(f"{path} has no 'train_config': it was not written by sync-env train")
    return data


class MixedTeam(Controller):
    """A team whose followers run different policies, given follower by follower.

    Follower i's torque is row i of ``members[i]``'s output. Each distinct member is
    called once per step on the whole observation batch (every policy reads only each
    agent's own observation row, so the rows it does not drive change nothing for the
    rows it does), and reset with the team. A member that is a :class:`Controller`
    has its state in the team's (its pure step is used; its own ``state`` is left
    alone); any other policy keeps its own and is called as it is.

    Args:
        specs: one AgentSpec per follower.
        members: m policies (controllers or learned policies), one per follower; the
            same object may drive several followers.
    """

    def __init__(self, specs: SpecsLike, members: Sequence[Controller]) -> None:
        super().__init__(specs, hold_compensation=False)  # each member applies its own
        members = list(members)
        if len(members) != self.m:
            raise ValueError(f"a mixed team needs one policy per follower ({self.m}), got {len(members)}")
        self.members = members
        self.groups: list[tuple[Controller, list[int]]] = []
        for i, policy in enumerate(members):
            if not callable(policy):
                raise TypeError(f"member {i} must be a batched policy, got {type(policy).__name__}")
            for existing, rows in self.groups:
                if existing is policy:
                    rows.append(i)
                    break
            else:
                self.groups.append((policy, [i]))

    # The team's law state holds one state per distinct member: a Controller's State,
    # stepped by its pure step; None for any other policy, which keeps its own state
    # and is called and reset through its stateful API.

    def _law(
        self, law_state: tuple[Any, ...], obs: FloatArray, reuse: bool
    ) -> tuple[tuple[Any, ...], FloatArray]:
        tau = np.empty((obs.shape[0], self.m, self.n))
        states = []
        for (policy, rows), state in zip(self.groups, law_state, strict=True):
            if isinstance(policy, Controller):
                state, out = policy.step(state, obs, reuse=reuse)
            else:
                out = policy(obs)
            tau[:, rows] = np.asarray(out, dtype=np.float64)[:, rows]
            states.append(state)
        return tuple(states), tau

    def _init_law_state(self, num_envs: int) -> Members:
        states = []
        for policy, _ in self.groups:
            if isinstance(policy, Controller):
                states.append(policy.init_state(num_envs))
            else:
                reset_policy(policy, None, num_envs)
                states.append(None)
        return tuple(states)

    def _reset_law_state(self, law_state: Members, mask: BoolArray, reuse: bool) -> Members:
        states = []
        for (policy, _), state in zip(self.groups, law_state, strict=True):
            if isinstance(policy, Controller):
                states.append(policy.reset_state(state, mask, reuse=reuse))
            else:
                reset_policy(policy, mask, len(mask))
                states.append(None)
        return tuple(states)

    def signals_of(self, state: State | None) -> dict[str, FloatArray]:
        """Each member's (B, m) signals on the followers it drives (NaN elsewhere)."""
        out: dict[str, FloatArray] = {}
        members = [None] * len(self.groups) if state is None else state.law
        for (policy, rows), member in zip(self.groups, members, strict=True):
            if isinstance(policy, Controller):
                signals = policy.signals_of(member)
            else:
                get = getattr(policy, "signals", None)
                signals = get() if callable(get) else {}
            for name, value in signals.items():
                arr = np.asarray(value, dtype=float)
                if arr.ndim != 2:
                    continue  # per-env signals of one member do not describe the team
                merged = out.setdefault(name, np.full(arr.shape, np.nan))
                merged[:, rows] = arr[:, rows]
        return out

    def config(self) -> dict[str, Any]:
        return {
            "controller": type(self).__name__,
            "members": {
                self.agents[i]: p.config() if hasattr(p, "config") else type(p).__name__
                for i, p in enumerate(self.members)
            },
        }
