"""The run directory of the M-DeMoRL recipes: its checkpoint, its logs, its eval curve.

``recipes/demorl.py`` and ``recipes/hil.py`` open a run dir with ``learner.open_run`` (start,
resume with the config checked, or overwrite); what they write in it is made here: the
checkpoint (:func:`save_checkpoint`, atomic; :func:`load_checkpoint`, checked; the RNG and
buffer states and :class:`Progress` in it), the logger under ``<run_dir>/logs`` restored on
resume (:func:`make_logger`, :func:`resumed_logger_state`, :func:`truncate_logs`,
:func:`purge_tensorboard_after`), Hydra's record of the command (:func:`hydra_record_on_acceptance`)
and the eval curve (``eval.csv``, ``learning_curve.png``). ``recipes/utils.py`` holds the
``make_*`` builders.
"""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig
from torchrl.checkpoint import GlobalRNGState
from torchrl.record.loggers import get_logger
from utils import make_env, make_sac

from torchrl_demorl.model_based import filled_buffer_state, load_filled_buffer_state

#: Version of the checkpoint layout; older checkpoints are refused with a message.
CHECKPOINT_FORMAT = 2


LOG_DIR = "logs"  # relative to the run dir, in the checkpoint too


def make_logger(cfg: DictConfig, run_dir: Path, state_dict: dict | None = None):
    """TorchRL's logger under ``<run_dir>/logs``, wherever the run dir is now.

    ``state_dict`` (from :func:`logger_state`) restores the logger's counters
    (and wandb's run id); its directory is always the current run dir's, so a
    moved or copied run logs in place, never into the directory it came from.
    """
    if cfg.logger.backend == "none":
        return None
    kwargs = {}
    if cfg.logger.backend == "wandb":
        kwargs["wandb_kwargs"] = {
            "mode": cfg.logger.wandb_mode,
            "project": cfg.logger.project,
            "dir": str(run_dir),
        }
    if state_dict is not None:
        state_dict = {**state_dict, "log_dir": str(run_dir / LOG_DIR)}
    return get_logger(
        cfg.logger.backend,
        logger_name=str(run_dir / LOG_DIR),
        experiment_name=f"{cfg.task.name}-{cfg.preset.name}-seed{cfg.seed}",
        state_dict=state_dict,
        **kwargs,
    )


def resumed_logger_state(cfg: DictConfig, ckpt: dict | None, run_dir: Path) -> dict | None:
    """The checkpoint's logger state for :func:`make_logger`, if it is this backend's.

    ``logger.backend`` may change on a resume (a budget key): the other backend's state
    (a CSV logger's counters given to wandb: "saved W&B logger state has no run ID") is
    dropped, said so, and the new backend's log starts at the checkpoint's step.
    """
    if ckpt is None:
        return None
    stored = (ckpt.get("config") or {}).get("logger", {}).get("backend")
    if stored is not None and stored != cfg.logger.backend:
        print(
            f"logger.backend changed on resume ({stored} -> {cfg.logger.backend}): a new "
            f"{cfg.logger.backend} log starts at env step {ckpt['progress']['env_steps']}; the "
            f"{stored} logs before it stay in {run_dir / LOG_DIR}"
        )
        return None
    return ckpt.get("logger")


def check_run_dir_argument(argv: list[str]) -> None:
    """``run_dir=...`` on the command line, refused before Hydra makes it (Hydra's own
    traceback otherwise): an existing file, or a directory that cannot be created."""
    if any(arg in ("-m", "--multirun") for arg in argv):
        return  # a sweep's values are each job's
    for arg in argv:
        key, _, value = arg.partition("=")
        if key.lstrip("+") != "run_dir" or not value or "${" in value:
            continue
        path = Path(value)
        if path.exists() and not path.is_dir():
            raise SystemExit(
                f"error: run_dir={value}: is a file, not a directory; allowed: a directory "
                "(a new one, or one holding a run)"
            )
        try:
            path.mkdir(parents=True, exist_ok=True)
            writable = os.access(path, os.W_OK)
        except OSError as err:
            raise SystemExit(
                f"error: run_dir={value}: cannot be created ({err.strerror or err}); allowed: "
                "a directory this user can create and write"
            ) from None
        if not writable:
            raise SystemExit(
                f"error: run_dir={value}: is not writable by this user; allowed: a directory "
                "this user can create and write"
            )


def purge_tensorboard_after(logger, step: int) -> None:
    """Hide the TensorBoard events a killed run wrote after its checkpoint at ``step``.

    TensorBoard drops every earlier event with a step at or above a ``SessionLog.START``
    event's (SummaryWriter's ``purge_step`` does the same; TorchRL's logger does not expose
    it, so the event is written here, first in the resumed run's file).
    """
    from tensorboard.compat.proto.event_pb2 import Event, SessionLog

    writer = logger.experiment.file_writer
    writer.add_event(Event(step=step + 1, session_log=SessionLog(status=SessionLog.START)))
    writer.flush()


def logger_state(logger) -> dict | None:
    """The logger's state for a checkpoint, its directory relative to the run dir."""
    if logger is None or not hasattr(logger, "state_dict"):
        return None
    return {**logger.state_dict(), "log_dir": LOG_DIR}


def truncate_logs(run_dir: Path, step: int) -> int:
    """Drop the CSV log rows written after ``step`` (a checkpoint's); returns how many.

    A run killed after its last checkpoint has logged rows the resumed run
    will log again; without this they would appear twice. (TensorBoard files
    get :func:`purge_tensorboard_after` instead; wandb drops steps below its
    current one.)
    """
    dropped = 0
    for path in (run_dir / LOG_DIR).rglob("*.csv"):
        lines = path.read_text().splitlines()
        keep = []
        for line in lines:
            head = line.split(",", 1)[0]
            try:
                if int(float(head)) > step:
                    dropped += 1
                    continue
            except ValueError:
                pass
            keep.append(line)
        if len(keep) != len(lines):
            path.write_text("".join(f"{line}\n" for line in keep))
    return dropped


@contextmanager
def hydra_record_on_acceptance():
    """Hydra's record of this command replaces the run dir's ``.hydra/`` only if the run starts.

    Hydra writes ``config.yaml`` and ``overrides.yaml`` before ``main`` runs, into
    ``hydra.output_subdir`` (``.hydra.pending`` in ``config/config.yaml``): a start
    refused inside this block (a bad config, a finished run, a resume mismatch)
    deletes that pending record and leaves the run's own ``.hydra/`` as it was; an
    accepted one moves it into place.
    """
    pending = None
    if HydraConfig.initialized() and HydraConfig.get().output_subdir is not None:
        pending = Path(HydraConfig.get().runtime.output_dir) / HydraConfig.get().output_subdir
    try:
        yield
    except BaseException:
        if pending is not None:
            shutil.rmtree(pending, ignore_errors=True)
        raise
    if pending is not None and pending.name != ".hydra" and pending.exists():
        record = pending.with_name(".hydra")
        shutil.rmtree(record, ignore_errors=True)
        os.replace(pending, record)


def clear_run_dir(run_dir: Path, *, also: tuple[Path, ...] = ()) -> None:
    """``overwrite=true``: remove the previous run's checkpoint, logs, curve and eval table
    (and ``also``: ``recipes/hil.py``'s transition log)."""
    for path in also:
        shutil.rmtree(path, ignore_errors=True)
    shutil.rmtree(run_dir / LOG_DIR, ignore_errors=True)
    for name in ("checkpoint.pt", "checkpoint.tmp", "eval.csv", "learning_curve.png"):
        (run_dir / name).unlink(missing_ok=True)
    for wandb_dir in run_dir.glob("wandb"):
        shutil.rmtree(wandb_dir, ignore_errors=True)


@dataclass
class Progress:
    """Counters that a checkpoint restores (everything but networks and data)."""

    env_steps: int = 0
    epoch: int = 0
    updates: int = 0
    last_model_fit: int = -(10**9)
    eval_steps: list = field(default_factory=list)
    eval_returns: list = field(default_factory=list)
    timers: dict = field(
        default_factory=lambda: {"env": 0.0, "model": 0.0, "imagine": 0.0, "sac": 0.0}
    )

    def state_dict(self) -> dict:
        return asdict(self)


def rng_state() -> dict:
    """Python, NumPy, torch CPU and (when initialised) CUDA RNG states (TorchRL's ``GlobalRNGState``)."""
    return GlobalRNGState().state_dict()


def set_rng_state(state: dict) -> None:
    """Restore :func:`rng_state`; a CUDA state is skipped (said so) where CUDA is unavailable."""
    if "torch_cuda" in state and not torch.cuda.is_available():
        print("the checkpoint's CUDA RNG state is not restored: CUDA is unavailable here")
        state = {k: v for k, v in state.items() if k != "torch_cuda"}
    GlobalRNGState().load_state_dict(state)


def buffer_state(buffer) -> dict:
    """The filled part of a replay buffer (see :func:`~torchrl_demorl.model_based.filled_buffer_state`)."""
    return filled_buffer_state(buffer)


def load_buffer_state(buffer, state: dict) -> None:
    load_filled_buffer_state(buffer, state)


def save_checkpoint(path: Path, payload: dict) -> None:
    """Write atomically: a kill mid-write leaves the previous checkpoint intact.

    One ``torch.save`` file written to a temporary name, fsynced, then renamed
    over the old one (``os.replace`` is atomic). ``torchrl.checkpoint`` is used
    for what fits: ``GlobalRNGState`` (RNG states, CUDA included) and
    ``StopOnSignal`` (SIGINT/SIGTERM). Its ``Checkpoint``/``RunCheckpointer``
    are not, for two reasons read in torchrl 0.15's source:
    ``Checkpoint.save`` publishes by first renaming the old checkpoint to a
    backup and then the new one into place (``Checkpoint._publish_path``), so
    a SIGKILL between the two renames leaves no checkpoint at the path (this
    recipe's guarantee is that a kill, even inside the write, loses nothing);
    and ``resume_config`` merges the command line *over* the stored config,
    whereas a resumed run here must refuse any run-shaping difference.

    Raises:
        SystemExit: the file cannot be written (e.g. a full disk), with one
            line saying so; the previous checkpoint is left as it was.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    try:
        torch.save(payload, tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except (OSError, RuntimeError) as err:
        tmp.unlink(missing_ok=True)
        raise SystemExit(
            f"error: cannot write the checkpoint {path} ({err}): is the disk full or read-only? "
            "The previous checkpoint is intact."
        ) from err


def load_trained_actor(run_dir: Path, device: torch.device | None = None):
    """``(actor, cfg, checkpoint)`` of the run in ``run_dir``: its SAC weights in its config's
    networks (the renderers and the benchmarks that score a finished run)."""
    from omegaconf import OmegaConf

    device = torch.device("cpu") if device is None else device
    ckpt = load_checkpoint(Path(run_dir) / "checkpoint.pt")
    cfg = OmegaConf.create(ckpt["config"])
    actor, loss, _, _ = make_sac(cfg, make_env(cfg, seed=0, device=device), device)
    loss.load_state_dict(ckpt["sac"])
    return actor, cfg, ckpt


def load_checkpoint(path: Path) -> dict:
    """Load a checkpoint, or fail loudly (never a silent fresh start)."""
    if not path.exists():
        raise FileNotFoundError(
            f"resume=true but no checkpoint at {path}; run without resume to start fresh"
        )
    try:
        ckpt = torch.load(path, weights_only=False)
    except Exception as err:  # corrupt or truncated file
        raise RuntimeError(
            f"checkpoint {path} is unreadable ({err}); refusing to start fresh"
        ) from err
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise RuntimeError(
            f"checkpoint {path} has another layout (format {ckpt.get('format') if isinstance(ckpt, dict) else '?'}"
            f", this recipe writes {CHECKPOINT_FORMAT}); refusing to resume from it: "
            "overwrite=true starts over"
        )
    check_checkpoint_state(path, ckpt)
    return ckpt


#: The checkpoint entries holding learned state (networks, optimisers, the world model and its
#: trainer); the data buffers are checked where they are read (a model fit names bad rows).
LEARNED_STATE = ("sac", "optimizers", "model_based")


DATA_STATE = ("d_mpc",)


def check_checkpoint_state(path: Path, ckpt: dict) -> None:
    """Refuse a checkpoint whose learned state holds NaN/inf, naming the file and the tensors.

    Raises:
        RuntimeError: one message: the file, how many tensors are bad and the first ones.
    """
    bad = [
        f"{name} ({int(value.isnan().sum())} NaN, {int(value.isinf().sum())} inf "
        f"of {value.numel()})"
        for name, value in _tensors({k: ckpt.get(k) for k in LEARNED_STATE})
        if value.is_floating_point() and not bool(value.isfinite().all())
    ]
    if bad:
        shown = ", ".join(bad[:6]) + (f" and {len(bad) - 6} more" if len(bad) > 6 else "")
        raise RuntimeError(
            f"checkpoint {path} is bad: non-finite values in {len(bad)} of its learned "
            f"tensors: {shown}; refusing to resume from it (the run diverged before this "
            "checkpoint was written): resume from an earlier copy, or overwrite=true starts over"
        )


def _tensors(tree, prefix: str = ""):
    """``(dotted name, tensor)`` of every tensor in nested dicts and lists (not data buffers)."""
    if isinstance(tree, torch.Tensor):
        yield prefix.rstrip("."), tree
    elif isinstance(tree, dict) or hasattr(tree, "items"):
        for key, value in tree.items():
            if key not in DATA_STATE:
                yield from _tensors(value, f"{prefix}{key}.")
    elif isinstance(tree, list | tuple):
        for i, value in enumerate(tree):
            yield from _tensors(value, f"{prefix}{i}.")


def write_eval_csv(path: Path, steps, returns) -> None:
    """The eval curve as ``env_steps,eval_return`` rows (read by ``recipes/plot.py``)."""
    lines = ["env_steps,eval_return"] + [f"{s},{r:.6g}" for s, r in zip(steps, returns)]
    path.write_text("\n".join(lines) + "\n")


def read_eval_csv(path: Path) -> tuple[list[int], list[float]]:
    rows = [line.split(",") for line in path.read_text().splitlines()[1:] if line]
    return [int(r[0]) for r in rows], [float(r[1]) for r in rows]


def plot_learning_curve(steps, returns, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(steps, returns, marker="o")
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval return (deterministic)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
