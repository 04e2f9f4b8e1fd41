"""What rank 0 shows: tensorboard scalars and histograms, and a compact console progress line."""

from __future__ import annotations

import time
from collections import deque
from pathlib import Path

import numpy as np
from torch.utils.tensorboard import SummaryWriter
from torch.utils.tensorboard.summary import hparams

from a3c.config import Config, hparams_markdown
from a3c.rundir import write_json

# In the order of the gradient header's statistics (comm.G_STATS).
UPDATE_TAGS = (
    "losses/policy_loss",
    "losses/value_loss",
    "losses/entropy",
    "losses/grad_norm",
    "losses/advantage_rms",
    "losses/loss_scale",
    "model/dormant_units",
    "losses/entropy_coef",
    "losses/anchor_kl",
    "losses/anchor_weight",
    "losses/kl_predicted",
    "losses/kl_scale",
    "losses/sil_loss",
    "losses/sil_share",
    "policy/importance_ratio",
)
# --algo ddqn's, in the order of a3c/dqn_worker.QStats (the header's first slots; the rest are unused)
DDQN_TAGS = (
    "losses/td_loss",
    "q/mean_q",
    "q/td_error",
    "losses/grad_norm",
    "q/epsilon",
    "replay/fill",
    "replay/ratio",
    "q/target_age",
    "q/expert_share",
)


def hms(seconds: float) -> str:
    if not np.isfinite(seconds):
        return "?"
    s = int(seconds)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


class Monitor:
    """Aggregates per-update statistics between log points, so the apply loop only appends to lists."""

    def __init__(self, cfg: Config, run_dir: Path, start_frame: int = 0, returns=(), resumed: bool = False):
        """A resumed run continues its curves: points the interrupted run wrote past its checkpoint are purged
        (tensorboard's purge_step), so no frame appears twice or goes back."""
        self.cfg = cfg
        self.writer = SummaryWriter(log_dir=str(run_dir), purge_step=start_frame if resumed else None)
        self.status_path = run_dir / "status.json"
        # hparams are written at frame 0: after a resume past it, tensorboard would read them as a restart
        if not start_frame:
            self.writer.add_text("hyperparameters", hparams_markdown(cfg))
            # Written into this run's own event file, not a sub-run, so the HParams tab links to these curves.
            for summary in hparams(cfg.to_dict(), {"charts/episodic_return": 0.0}):
                self.writer.file_writer.add_summary(summary)
        self.returns: deque[float] = deque(returns, maxlen=cfg.return_window)
        self.updates: list[tuple[float, ...]] = []
        self.lags: list[int] = []
        self.start = self.last_time = time.monotonic()
        self.start_frames = self.last_frames = start_frame
        self.last_logged = -1

    def record_update(self, stats, lag: int) -> None:
        """One gradient's statistics, in UPDATE_TAGS' order (the header's G_STATS block, copied: the buffer is
        reused for the next message)."""
        self.updates.append(tuple(float(x) for x in stats))
        self.lags.append(lag)

    def record_episode(self, ret: float, length: int, frame: int) -> None:
        self.returns.append(ret)
        self.writer.add_scalar("charts/episodic_return", ret, frame)
        self.writer.add_scalar("charts/episodic_length", length, frame)

    def mean_return(self) -> float:
        return float(np.mean(self.returns)) if self.returns else float("nan")

    def due(self, now: float) -> bool:
        return now - self.last_time >= self.cfg.log_interval

    def log(self, frame: int, updates: int, episodes: int, lr: float, extra: dict[str, float], best: float) -> None:
        if frame == self.last_logged:
            return  # nothing trained since the last point (the final log right after a regular one)
        self.last_logged = frame
        now = time.monotonic()
        fps = (frame - self.last_frames) / max(now - self.last_time, 1e-9)
        w = self.writer
        w.add_scalar("charts/fps", fps, frame)
        w.add_scalar("charts/learning_rate", lr, frame)
        w.add_scalar("charts/updates", updates, frame)
        if self.updates:
            columns = np.array(self.updates, dtype=np.float64)
            tags = DDQN_TAGS if self.cfg.algo == "ddqn" else UPDATE_TAGS
            for tag, value in zip(tags, columns.mean(axis=0)):
                if tag != "policy/importance_ratio" or self.cfg.gradient_at == "latest":
                    w.add_scalar(tag, value, frame)
            w.add_histogram("losses/grad_norm_hist", columns[:, 3], frame)
            if self.cfg.kl_limit or self.cfg.kl_target:
                # a spike of one update is what the bound is for: the interval's mean would hide it
                w.add_scalar(
                    "losses/kl_predicted_max", float(columns[:, UPDATE_TAGS.index("losses/kl_predicted")].max()), frame
                )
            w.add_scalar("policy/lag_mean", float(np.mean(self.lags)), frame)
            w.add_scalar("policy/lag_max", float(np.max(self.lags)), frame)
            # integer bins, so each bar is one lag value
            lags = np.array(self.lags)
            w.add_histogram("policy/lag_hist", lags, frame, bins=np.arange(-0.5, lags.max() + 1.5))
        for tag, value in extra.items():
            w.add_scalar(tag, value, frame)
        self.updates.clear()
        self.lags.clear()
        w.flush()  # so `tensorboard --logdir runs` shows the run as it goes, not two minutes late
        self.last_time, self.last_frames = now, frame
        self.console(frame, fps, updates, episodes, best, now)
        self.status(frame, fps, updates, episodes, best)

    def console(self, frame: int, fps: float, updates: int, episodes: int, best: float, now: float) -> None:
        total = self.cfg.total_frames
        overall_fps = (frame - self.start_frames) / max(now - self.start, 1e-9)
        eta = (total - frame) / overall_fps if overall_fps > 0 else float("inf")
        line = (
            f"[{100 * frame / total:5.1f}%] frames {frame:,}/{total:,}  fps {fps:,.0f}  updates {updates:,}  "
            f"episodes {episodes:,}  return({len(self.returns)}) {self.mean_return():.1f}  best {best:.1f}  "
            f"elapsed {hms(now - self.start)}  ETA {hms(max(eta, 0))}"
        )
        # One plain line per interval: mpirun forwards output through a pty, and "\r" would garble log files.
        print(line, flush=True)

    def status(self, frame: int, fps: float, updates: int, episodes: int, best: float) -> None:
        """The console line's figures as JSON, replaced at every log point, for scripts that watch a run."""
        mean = self.mean_return()
        state = {
            "frames": frame, "total_frames": self.cfg.total_frames, "fps": fps, "updates": updates,
            "episodes": episodes, "mean_return": mean if np.isfinite(mean) else None,
            "best_return": best if np.isfinite(best) else None, "time": time.time(),
        }  # fmt: skip
        try:
            write_json(self.status_path, state)
        except OSError:
            pass  # a full disk: the checkpoint's failure is the one reported

    def note(self, tag: str, text: str, frame: int) -> None:
        self.writer.add_text(tag, text, frame)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
