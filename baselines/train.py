"""``sync-env train``: train a shared (parameter-sharing) policy with stable-baselines3.

Reads top to bottom: configuration -> scenario and scripted law -> training env ->
model -> learn with checkpoints -> final model. Every setting is a field of
:class:`sync_env.baselines.rl_config.TrainConfig` and a ``--field-name`` option.

A run folder holds::

    config.json            the exact TrainConfig, scenario options and versions (written first)
    tb/                    TensorBoard logs (rollout/ep_rew_mean is the env's own return)
    checkpoints/step_N/    periodic checkpoints, each written to a temporary folder and renamed
    model.zip              the final model, with vecnormalize.pkl (observation statistics)
    model.json             the configuration beside it, plus timesteps, wall-clock and throughput

Every model folder (the run folder, each checkpoint) is self-contained and loads
with ``agents.LearnedPolicy.load(folder, specs)``. Ctrl-C or SIGTERM only sets a flag:
training stops at the next environment step, writes a checkpoint there (never in the
middle of another write) and exits with 130. ``--resume FOLDER`` continues from the
newest complete model (the final one or a checkpoint; an unreadable one is reported
and the next older one used); a finished run is reported and left as it is.

One process at a time trains a run folder: ``train`` holds a lock on it (the file
``.NAME.lock`` beside the folder as resolved), so a ``--resume`` while the run trains, or
two at once, stop with an error and change nothing. config.json records a run id and a
digest of the configuration: ``--resume`` refuses a config.json edited since, and
checkpoint pruning deletes only ``step_N`` folders (never a symlink) whose model.json
carries this run's id, so a checkpoints folder shared with another run keeps its
entries. A run folder killed before it had a config.json holds nothing: ``--out`` on it
starts the run there.

PPO/SAC optimise the env's own reward (:mod:`sync_env.reward`): bounded, and with the
divergence charge sized for ``gamma`` (passed to the env as ``reward.discount``), so
no training wrapper changes it. ``--critic central`` trains MAPPO: the value function
also reads the global state (:mod:`sync_env.agents.central_critic`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import shutil
import signal
import sys
import time
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, get_args

import numpy as np
from sync_env.agents.learned import INTEGRITY_KEY, read_train_json, seal, verify
from sync_env.agents.residual import make_law
from sync_env.baselines import progress as progress_bars
from sync_env.baselines.arguments import (
    CommandParser,
    UsageError,
    folder_path,
    nonneg_int,
    positive_float,
    positive_int,
)
from sync_env.baselines.output import FolderLock, FolderLockError, write_json
from sync_env.baselines.rl_config import Algorithm, Critic, Mode, Schedule, TrainConfig
from sync_env.baselines.scenarios import build_scenario

from sync_env import Scenario, describe_agents
from sync_env.extras import require

if TYPE_CHECKING:  # stable-baselines3 is imported when training starts, not for --help
    from stable_baselines3.common.vec_env import VecEnv, VecNormalize

CHECKPOINTS = "checkpoints"
KEEP_CHECKPOINTS = 2


# ----------------------------------------------------------------------------- set-up


def training_scenario(cfg: TrainConfig) -> Scenario:
    """The training scenario: the preset, with the episode length, the plant's masses
    (off the controllers' nominal model) and the reward's discount as configured."""
    overrides: dict[str, Any] = {"reward": {"discount": cfg.gamma}}
    if cfg.horizon is not None:
        overrides["horizon"] = cfg.horizon
    return build_scenario(cfg.scenario, overrides, mass_mismatch=cfg.mass_mismatch)


def build_env(cfg: TrainConfig, scenario: Scenario) -> VecNormalize:
    """SB3 adapter -> VecMonitor (env returns) -> VecNormalize (observations only)."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from sync_env.fronts.sb3_vec_env import SyncSB3VecEnv

    m = scenario.num_followers
    learned = check_learned(cfg, scenario)
    needs_law = cfg.mode == "residual" or len(learned) < m
    law = make_law(cfg.law, describe_agents(scenario), scenario=cfg.scenario) if needs_law else None
    env = SyncSB3VecEnv(
        scenario,
        num_envs=cfg.num_envs,
        learned=learned,
        scripted=law,
        residual_scale=cfg.residual_scale if cfg.mode == "residual" else None,
        critic_state=cfg.critic == "central",
    )
    return VecNormalize(VecMonitor(env), norm_obs=True, norm_reward=False, gamma=cfg.gamma)


def check_learned(cfg: TrainConfig, scenario: Scenario) -> tuple[int, ...]:
    """The learned followers' indices (every follower for ``()``); ValueError if one is
    beyond the scenario's followers."""
    m = scenario.num_followers
    learned = cfg.learned or tuple(range(m))
    if any(i >= m for i in learned):
        raise ValueError(f"learned followers {cfg.learned} out of range: the scenario has {m} followers")
    return learned


def build_model(cfg: TrainConfig, env: VecEnv, tb_dir: Path) -> Any:
    import stable_baselines3 as sb3

    policy_kwargs: dict[str, Any] = {"net_arch": list(cfg.net_arch), "log_std_init": cfg.log_std_init}
    common = {
        "learning_rate": cfg.learning_rate
        if cfg.lr_schedule == "constant"
        else LinearDecay(cfg.learning_rate),
        "gamma": cfg.gamma,
        "seed": cfg.seed,
        "device": "cpu",
        "tensorboard_log": str(tb_dir),
        "verbose": 0,
    }
    policy: Any = "MlpPolicy"
    if cfg.algorithm == "PPO":
        if cfg.critic == "central":
            from sync_env.agents.central_critic import CentralCriticPolicy  # only a central critic needs it

            policy = CentralCriticPolicy
            policy_kwargs["local_dim"] = env.get_attr("layout", [0])[0].dim
        fields = PPO_FIELDS
    else:
        fields = SAC_FIELDS
    own = {name: getattr(cfg, name) for name in fields}
    return getattr(sb3, cfg.algorithm)(policy, env, policy_kwargs=policy_kwargs, **own, **common)


# the TrainConfig fields each algorithm takes as keyword arguments of the same name
PPO_FIELDS = (
    "n_steps", "batch_size", "n_epochs", "gae_lambda", "clip_range", "ent_coef",
    "normalize_advantage", "max_grad_norm",
)  # fmt: skip
SAC_FIELDS = ("buffer_size", "batch_size", "learning_starts", "tau", "train_freq", "gradient_steps")


@dataclasses.dataclass(frozen=True)
class LinearDecay:
    """SB3 learning-rate schedule: ``initial`` × the fraction of training remaining."""

    initial: float

    def __call__(self, progress_remaining: float) -> float:
        return self.initial * progress_remaining


# ----------------------------------------------------------------------------- saving


def save_model_folder(folder: Path, model: Any, info: dict[str, Any]) -> None:
    """model.zip, vecnormalize.pkl (and SAC's replay_buffer.pkl), model.json into ``folder``.

    model.json goes last and the old one first, so a write cut short never leaves a
    folder that looks complete (see :func:`model_folders`). It records the size and
    sha256 of each file and a digest of the settings (:func:`sync_env.agents.learned.seal`),
    which every load checks before unpickling anything."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "model.json").unlink(missing_ok=True)
    model.save(str(folder / "model.zip"))
    model.get_vec_normalize_env().save(str(folder / "vecnormalize.pkl"))
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None and info.get("checkpoint"):
        model.save_replay_buffer(str(folder / "replay_buffer.pkl"))
    write_json(folder / "model.json", {**info, INTEGRITY_KEY: seal(folder, info["train_config"])})


def save_checkpoint(run: Path, model: Any, info: dict[str, Any]) -> Path | None:
    """checkpoints/step_N: written in full to a temporary folder, then renamed, so a
    checkpoint folder is always complete; of this run's checkpoints (model.json with
    ``info["run_id"]``, real folders, never a symlink) the newest KEEP_CHECKPOINTS are
    kept, and nothing else is ever deleted. None if step_N exists and is another run's."""
    root = run / CHECKPOINTS
    root.mkdir(exist_ok=True)
    run_id = info.get("run_id")
    final = root / f"step_{model.num_timesteps:010d}"
    if final.exists() or final.is_symlink():
        if _written_by(final, run_id):
            return final
        print(
            f"sync-env train: {final} is not this run's; it is kept and this step not saved", file=sys.stderr
        )
        return None
    tmp = root / f".tmp_{final.name}.{run_id or os.getpid()}"  # this run's own temporary name
    if tmp.is_symlink():
        tmp.unlink()  # the link only, never what it points to
    elif tmp.exists():
        shutil.rmtree(tmp)  # this run's own, left by a kill
    try:
        save_model_folder(tmp, model, {**info, "checkpoint": True})
    except BaseException:  # a full disk, say: the half-written folder would keep it full
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    os.replace(tmp, final)
    ours = sorted(p for p in _checkpoint_folders(root) if not p.is_symlink() and _written_by(p, run_id))
    for old in ours[:-KEEP_CHECKPOINTS]:
        shutil.rmtree(old)
    return final


def _checkpoint_folders(root: Path) -> list[Path]:
    """The step_N entries of a checkpoints folder (never a stray name)."""
    return sorted(p for p in root.glob("step_*") if p.name[5:].isdigit())


def _written_by(folder: Path, run_id: str | None) -> bool:
    """``folder`` is a checkpoint written by run ``run_id`` (its model.json says so);
    False for a run without an id (written before runs had one): nothing is proven."""
    if run_id is None:
        return False
    try:
        return json.loads((folder / "model.json").read_text()).get("run_id") == run_id
    except (OSError, ValueError, AttributeError):
        return False


def model_folders(run: Path, run_id: str | None = None) -> list[tuple[int, Path]]:
    """Every complete model folder of a run, newest first: (timesteps, folder). The
    final model (the run folder) and each checkpoint count (with ``run_id``, only the
    checkpoints that run wrote: a shared checkpoints folder holds others'); a folder
    whose model.json is unreadable or lacks its model files is left out (a stray or
    broken folder is never taken for a model)."""
    found = []
    checkpoints = _checkpoint_folders(run / CHECKPOINTS)
    if run_id is not None:
        checkpoints = [p for p in checkpoints if _written_by(p, run_id)]
    for folder in [run, *checkpoints]:
        if not all((folder / name).is_file() for name in ("model.zip", "vecnormalize.pkl", "model.json")):
            continue
        try:
            timesteps = int(json.loads((folder / "model.json").read_text())["timesteps"])
        except (OSError, ValueError, KeyError, TypeError):
            print(f"sync-env train: ignoring {folder}: its model.json is unreadable", file=sys.stderr)
            continue
        found.append((timesteps, folder))
    return sorted(found, key=lambda item: (item[0], item[1] == run), reverse=True)


def versions() -> dict[str, str]:
    import gymnasium
    import stable_baselines3
    import torch

    import sync_env

    return {
        "python": platform.python_version(),
        "sync_env": sync_env.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
    }


# ----------------------------------------------------------------------------- callbacks


def planned_steps(model: Any, total_timesteps: int) -> int:
    """The agent-steps ``model.learn`` will really take to reach ``total_timesteps``: SB3
    stops only at the end of a whole rollout (PPO: n_steps × sub-envs) or env step (SAC)."""
    chunk = getattr(model, "n_steps", 1) * model.n_envs
    done = model.num_timesteps
    return done + -(-(total_timesteps - done) // chunk) * chunk


def make_callback(
    cfg: TrainConfig,
    run: Path,
    info: dict[str, Any],
    clock: Clock,
    stop: StopRequest | None = None,
    progress: bool = True,
) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class _Callback(BaseCallback):
        """Progress bar, periodic atomic checkpoints, and a stop when a signal came."""

        def _on_training_start(self) -> None:
            self.bar = progress_bars.bar(
                progress,
                total=planned_steps(self.model, cfg.total_timesteps),
                initial=self.model.num_timesteps,
                unit="step",
                mininterval=2.0,
                desc=run.name,
            )
            self.last = self.model.num_timesteps

        def _on_step(self) -> bool:
            self.bar.update(self.model.num_timesteps - self.bar.n)
            if self.model.num_timesteps - self.last >= cfg.checkpoint_every:
                self.last = self.model.num_timesteps
                save_checkpoint(run, self.model, clock.budget(info, self.model.num_timesteps))
            return stop is None or stop.signum is None

        def _on_training_end(self) -> None:
            self.bar.close()

    return _Callback()


@dataclasses.dataclass
class Clock:
    """Training wall-clock across sessions (a resumed run adds to the earlier time)."""

    before: float = 0.0  # s spent in earlier sessions
    start: float = dataclasses.field(default_factory=time.perf_counter)

    def seconds(self) -> float:
        return self.before + time.perf_counter() - self.start

    def budget(self, info: dict[str, Any], timesteps: int) -> dict[str, Any]:
        wall = self.seconds()
        return {
            **info,
            "timesteps": int(timesteps),
            "wall_clock_s": round(wall, 2),
            "throughput_steps_per_s": round(timesteps / wall, 1) if wall > 0 else None,
        }


# ----------------------------------------------------------------------------- CLI


def build_parser() -> argparse.ArgumentParser:
    """``--out``/``--resume`` and one option per TrainConfig field, its docstring as the
    help. Every default is None, so that the options given can be told apart."""
    p = CommandParser(
        prog="sync-env train",
        description="Train a shared policy (plain or residual on a scripted law) with stable-baselines3.",
    )
    p.add_argument("--out", type=folder_path, help="run folder to create (must not exist)")
    p.add_argument(
        "--resume", type=folder_path, help="continue the run in this folder from its newest checkpoint"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="sb3",
        help="sb3 (default) or rllib: Ray RLlib PPO over env runners (see sync-env train --engine rllib -h)",
    )
    defaults = TrainConfig()

    def option(flag: str, help: str, **kwargs: Any) -> None:
        """An option whose help names the TrainConfig default."""
        default = getattr(defaults, flag[2:].replace("-", "_"))
        p.add_argument(flag, help=f"{help} (default: {default})", **kwargs)

    p.add_argument(
        "--algorithm",
        choices=get_args(Algorithm),
        help='RL algorithm from stable-baselines3: "PPO" or "SAC".',
    )
    option("--scenario", "Scenario preset the policy is trained on.", type=str)
    p.add_argument(
        "--mode",
        choices=get_args(Mode),
        help='"plain": τ = τ_max · a; "residual": τ = τ_law + residual_scale · a on ``law``.',
    )
    option(
        "--law",
        "Scripted law (by name) that is the residual's base and drives the followers not learned.",
        type=str,
    )
    option(
        "--residual-scale",
        "Bound of the residual correction per joint, N·m (used in residual mode only).",
        type=positive_float,
    )
    p.add_argument(
        "--critic",
        choices=get_args(Critic),
        help='PPO value function input: "local" (the agent\'s observation) or "central" '
        "(MAPPO: plus state()).",
    )
    option(
        "--learned",
        "0-based indices of the followers the policy drives; () means every follower.",
        type=nonneg_int,
        nargs="*",
    )
    option("--horizon", "Episode length, s; None: the preset's (rl: 10 s).", type=positive_float)
    option(
        "--mass-mismatch",
        "Plant masses = nominal × (1 + this); 0.3: the scripted law's model is 30%% too light.",
        type=float,
    )
    option(
        "--total-timesteps",
        "Training budget in agent-steps (one follower for one 10 ms control period is one step).",
        type=positive_int,
    )
    option(
        "--seed",
        "Seed of the policy, of SB3's generators and of the training envs' initial states.",
        type=nonneg_int,
    )
    option(
        "--num-envs",
        "Networks simulated in parallel; SB3 sees num_envs × (learned followers) sub-envs.",
        type=positive_int,
    )
    option(
        "--learning-rate",
        'Adam learning rate (PPO and SAC); the initial one under a "linear" schedule.',
        type=float,
    )
    p.add_argument(
        "--lr-schedule",
        choices=get_args(Schedule),
        help='Learning rate over training: "constant", or "linear" decay to 0 at total_timesteps.',
    )
    option(
        "--gamma",
        "Discount per 10 ms step (about 1 s); also the env's reward.discount (divergence charge).",
        type=float,
    )
    option("--net-arch", "Hidden layer sizes of the actor and of the critic.", type=int, nargs="*")
    option(
        "--log-std-init",
        "Initial log std of the Gaussian policy in the [-1, 1] action box (-1: σ ≈ 0.37).",
        type=float,
    )
    option("--n-steps", "PPO: steps per sub-env per rollout (rollout size n_steps × sub-envs).", type=int)
    option("--batch-size", "PPO minibatch size; SAC batch size.", type=int)
    option("--n-epochs", "PPO: optimisation epochs per rollout.", type=int)
    option(
        "--gae-lambda",
        "PPO: GAE λ (residual runs use 1.0, Monte-Carlo advantages; see docs/RL.md).",
        type=float,
    )
    option("--clip-range", "PPO: clipping range of the probability ratio.", type=float)
    option(
        "--normalize-advantage",
        "PPO: rescale advantages to zero mean and unit std per minibatch.",
        type=_parse_bool,
        metavar="{true,false}",
    )
    option("--ent-coef", "PPO: entropy bonus coefficient.", type=float)
    option("--max-grad-norm", "PPO: gradient-norm clip.", type=float)
    option("--buffer-size", "SAC: replay buffer size, transitions.", type=int)
    option(
        "--learning-starts",
        "SAC: transitions collected with the initial policy before learning starts.",
        type=int,
    )
    option("--tau", "SAC: Polyak coefficient of the target networks.", type=float)
    option("--train-freq", "SAC: vectorised env steps between gradient updates.", type=int)
    option("--gradient-steps", "SAC: gradient steps per update.", type=int)
    option(
        "--checkpoint-every",
        "Agent-steps between checkpoints (written atomically; the last one is kept).",
        type=int,
    )
    option(
        "--torch-threads",
        "torch CPU threads (the machine is shared; the simulator itself is single-threaded).",
        type=int,
    )
    return p


def _parse_bool(text: str) -> bool:
    if text.lower() in ("true", "1", "yes"):
        return True
    if text.lower() in ("false", "0", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def main(argv: Sequence[str] | None = None) -> int:
    """``sync-env train``; an interrupt outside training (while parsing or building the
    env) exits with 130 and one line, like one during training. ``--engine rllib`` hands
    the other arguments to :mod:`sync_env.baselines.rllib_train`."""
    argv = list(sys.argv[1:] if argv is None else argv)
    engine, rest = _engine(argv)
    if engine == "rllib":
        from sync_env.baselines import rllib_train

        return rllib_train.main(rest)
    try:
        return _main(rest)
    except KeyboardInterrupt:  # nothing is half-written outside train()'s own handling
        print("\nsync-env train: interrupted", file=sys.stderr)
        return 130


ENGINES = ("sb3", "rllib")


def _engine(argv: list[str]) -> tuple[str, list[str]]:
    """(the ``--engine`` given, default "sb3"; the other arguments)."""
    for i, arg in enumerate(argv):
        if arg == "--engine" or arg.startswith("--engine="):
            value = arg.split("=", 1)[1] if "=" in arg else (argv[i + 1] if i + 1 < len(argv) else "")
            if value not in ENGINES:
                raise UsageError(f"--engine must be one of {list(ENGINES)}, got {value!r}")
            return value, argv[:i] + argv[i + (1 if "=" in arg else 2) :]
    return "sb3", argv


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    require("rl", ["stable_baselines3", "torch"], "training")  # before any run folder is made
    show_progress = progress_bars.wanted("sync-env train", not args.no_progress)
    names = [f.name for f in dataclasses.fields(TrainConfig)]
    given = {name: getattr(args, name) for name in names if getattr(args, name) is not None}
    if (args.out is None) == (args.resume is None):
        print("sync-env train: give one of --out (a new run) or --resume (an existing run)", file=sys.stderr)
        return 2
    lock = None
    run_id = None
    try:
        run = args.resume if args.resume is not None else args.out
        if args.resume is not None:
            saved = _read_run_config(run / "config.json")
            extra = sorted(set(given) - {"total_timesteps"})
            if extra:
                raise ValueError(
                    f"--resume continues the run as configured in {run / 'config.json'}; only "
                    f"--total-timesteps may change, not {extra}"
                )
            _check_config_digest(run / "config.json", saved)
            run_id = saved.get("run_id")
            cfg = TrainConfig.from_dict({**saved["train_config"], **given})
        else:
            cfg = TrainConfig(**given)
    except (ValueError, TypeError, FileExistsError, FileNotFoundError) as exc:
        print(f"sync-env train: {exc}", file=sys.stderr)
        return 2
    check_learned(cfg, training_scenario(cfg))  # (the command's one-line error, or --debug's traceback)
    try:  # after the checks, so that a refused command writes nothing, and before anything is written
        lock = FolderLock(run, "sync-env train")  # held until the run has written its last file
        if args.resume is None and run.exists() and not _never_started(run):
            raise FileExistsError(
                f"{run} already exists; choose a new --out, or continue it with --resume {run}"
            )
    except (FileExistsError, FolderLockError) as exc:
        if lock is not None:
            lock.close()
        print(f"sync-env train: {exc}", file=sys.stderr)
        return 2
    try:
        return train(
            cfg,
            run,
            resume=args.resume is not None,
            argv=list(argv or sys.argv[1:]),
            progress=show_progress,
            run_id=run_id,
        )
    finally:
        lock.close()


def _never_started(run: Path) -> bool:
    """``run`` is a folder that train made and was killed in before config.json was
    whole: empty, or holding only write_atomic's temporary copies of config.json."""
    return (
        run.is_dir()
        and not run.is_symlink()
        and all(
            p.name.startswith(".config.json.") and p.name.endswith(".tmp") and p.is_file()
            for p in run.iterdir()
        )
    )


def _config_digest(train_config: Any) -> str:
    import hashlib

    text = json.dumps(train_config, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _check_config_digest(path: Path, saved: dict[str, Any]) -> None:
    """ValueError if config.json's train_config changed since the run wrote it (runs
    written before the digest existed are not checked here; see _policy_mismatch)."""
    recorded = saved.get("config_digest")
    if recorded is not None and recorded != _config_digest(saved["train_config"]):
        raise ValueError(
            f"{path} was edited after the run started (its train_config no longer matches the digest "
            "written with it); --resume continues the run as it was configured: restore the file, "
            "or start a new run with --out"
        )


def _policy_mismatch(model: Any, cfg: TrainConfig) -> str | None:
    """What differs between the saved network and the configuration (an edited config.json)."""
    kwargs = getattr(model, "policy_kwargs", {}) or {}
    arch = kwargs.get("net_arch")
    if arch is not None and list(arch) != list(cfg.net_arch):
        return (
            f"the saved model's network has layers {list(arch)} but config.json says net_arch "
            f"{list(cfg.net_arch)}: config.json was edited; restore it, or start a new run with --out"
        )
    return None


def train(
    cfg: TrainConfig,
    run: Path,
    resume: bool = False,
    argv: list[str] | None = None,
    progress: bool = True,
    run_id: str | None = None,
) -> int:
    """Train (or resume) the run in folder ``run``; returns an exit code (130: interrupted).
    ``run_id``: the resumed run's id (config.json); a new run gets a fresh one."""
    import torch

    run = Path(run).resolve()  # whatever the current folder is later, a run writes only here
    torch.set_num_threads(cfg.torch_threads)
    scenario = training_scenario(cfg)
    env = build_env(cfg, scenario)
    if not resume:
        run_id = uuid.uuid4().hex
    info = {
        "run_id": run_id,
        "train_config": cfg.to_dict(),
        "reward": dataclasses.asdict(scenario.reward),
        "versions": versions(),
        "command": ["sync-env", "train", *(argv or [])],
    }
    earlier_s = 0.0
    candidates = model_folders(run, run_id) if resume else []
    if resume and not candidates:  # stopped before its first checkpoint: nothing to lose
        print(f"{run} has no complete checkpoint yet: training it from step 0", file=sys.stderr)
        model = build_model(cfg, env, run / "tb")
    elif resume:
        if candidates[0][1] == run and candidates[0][0] >= cfg.total_timesteps:
            print(
                f"{run} has finished: its final model has {candidates[0][0]} steps of the "
                f"{cfg.total_timesteps} asked for; raise --total-timesteps to continue"
            )
            return 0
        loaded = _load_newest(candidates, env, cfg)
        if loaded is None:
            print(f"sync-env train: no model in {run} could be loaded (see above)", file=sys.stderr)
            return 2
        model, source, earlier_s = loaded
        mismatch = _policy_mismatch(model, cfg)
        if mismatch is not None:
            print(f"sync-env train: {mismatch}", file=sys.stderr)
            return 2
        model.tensorboard_log = str(run / "tb")  # the saved path may be relative to another folder
        env = model.get_env()
        model.set_random_seed(cfg.seed + model.num_timesteps)  # fresh episodes, reproducible
        print(f"resuming {run} from {source} ({model.num_timesteps} steps)", file=sys.stderr)
    else:
        run.mkdir(parents=True, exist_ok=True)  # exists only if _never_started: reused
        for leftover in run.glob(".config.json.*.tmp"):
            leftover.unlink()
        write_json(run / "config.json", {**info, "config_digest": _config_digest(info["train_config"])})
        model = build_model(cfg, env, run / "tb")
    remaining = cfg.total_timesteps - model.num_timesteps
    planned = planned_steps(model, cfg.total_timesteps)
    if remaining > 0 and planned > cfg.total_timesteps:  # say so rather than run past the bar
        chunk = getattr(model, "n_steps", 1) * model.n_envs
        print(
            f"sync-env train: training to {planned} steps (--total-timesteps {cfg.total_timesteps} "
            f"rounded up to whole rollouts of {chunk} steps)",
            file=sys.stderr,
        )
    clock = Clock(before=earlier_s)
    stop = StopRequest()
    # the handlers stay until every file is written: a signal never interrupts a write
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            if remaining > 0:
                model.learn(
                    remaining,
                    callback=make_callback(cfg, run, info, clock, stop, progress=progress),
                    reset_num_timesteps=False,
                    tb_log_name="run",
                )
        except KeyboardInterrupt:  # raised by code that bypasses the handlers (a callback, a thread)
            stop.signum = signal.SIGINT
        if stop.signum is not None:
            ckpt = save_checkpoint(run, model, clock.budget(info, model.num_timesteps)) or "not written"
            print(
                f"\ninterrupted ({signal.Signals(stop.signum).name}) at {model.num_timesteps} steps; "
                f"checkpoint {ckpt}; continue with: sync-env train --resume {run}",
                file=sys.stderr,
            )
            return 130
        final = clock.budget(info, model.num_timesteps)
        save_model_folder(run, model, final)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print(
        f"trained {final['timesteps']} steps in {final['wall_clock_s']} s "
        f"({final['throughput_steps_per_s']} steps/s); model: {run / 'model.zip'}",
        file=sys.stderr,
    )
    return 0


def _read_run_config(path: Path) -> dict[str, Any]:
    """A run folder's config.json; ValueError naming the file if it is not one."""
    if not path.is_file():
        if _never_started(path.parent):
            raise FileNotFoundError(
                f"{path} does not exist: the run was stopped before it wrote it, so nothing was trained; "
                f"start it with sync-env train --out {path.parent} (the folder is reused)"
            )
        raise FileNotFoundError(f"{path} does not exist: --resume needs a folder written by sync-env train")
    return read_train_json(path, "run configuration")


class StopRequest:
    """A signal handler that only records the signal (SIGINT, SIGTERM): training stops
    at the next environment step and checkpoints there, never inside a write."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, signum: int, frame: Any) -> None:
        self.signum = signum


def _load_newest(
    candidates: list[tuple[int, Path]], env: VecNormalize, cfg: TrainConfig
) -> tuple[Any, Path, float] | None:
    """(model, its folder, earlier wall-clock s) from the newest loadable model folder;
    a corrupt one is reported and the next older one tried."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.vec_env import VecNormalize
    from sync_env.agents.central_critic import load_objects

    for _, folder in candidates:
        try:
            saved = json.loads((folder / "model.json").read_text())
            verify(folder, saved)  # before anything in it is unpickled
            venv = VecNormalize.load(str(folder / "vecnormalize.pkl"), env.venv)
            model = getattr(sb3, cfg.algorithm).load(
                str(folder / "model.zip"),
                env=venv,
                device="cpu",
                custom_objects=load_objects(dataclasses.asdict(cfg)),
            )
            if (folder / "replay_buffer.pkl").exists():
                model.load_replay_buffer(str(folder / "replay_buffer.pkl"))
            return model, folder, float(saved.get("wall_clock_s", 0.0))
        except Exception as exc:  # any unreadable or foreign file: try the next older folder
            reason = f"{type(exc).__name__}: {exc}"
            print(f"sync-env train: cannot load {folder} ({reason}); trying an older one", file=sys.stderr)
    return None


if __name__ == "__main__":
    raise SystemExit(main())
