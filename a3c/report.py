"""What rank 0 reports: a tensorboard log point on the monitor's clock, and the summary.json of a segment.

A mixin of `Master`, which holds what these read: the counters, the guard, the optimizer, the monitor, the
waiter, and the segment's own tallies (gradients, lags, busy time, the phase clock).
"""

from __future__ import annotations

import time

from a3c import checkpoint
from a3c.counters import TAGS


class Reporting:
    def log_point(self) -> None:
        """One log point: the counters, rank 0's share of a core since the last point, and the lr."""
        cfg, c = self.cfg, self.counters
        with self.phases("log"):
            cpu, wall = time.process_time(), time.monotonic()
            cpu0, wall0, busy0, updates0 = self.marks
            clipped, self.optimizer.clipped = self.optimizer.clipped, 0
            extra = {tag: getattr(c, name) for name, tag in TAGS.items()}
            extra.update({
                "perf/master_cpu": (cpu - cpu0) / max(wall - wall0, 1e-9),
                "perf/master_busy": (self.busy - busy0) / max(wall - wall0, 1e-9),
                "health/rollbacks": self.guard.rollbacks,
                # elements whose step --update-clip bounded, per update, as a fraction of the network
                "optimizer/update_clipped": clipped / max(c.updates - updates0, 1) / self.trainable.numel(),
                "optimizer/kl_lr_scale": self.kl_scale.scale,
                "optimizer/critic_warmup": float(c.frames < cfg.critic_warmup),
            })  # fmt: skip
            self.marks = (cpu, wall, self.busy, c.updates)
            self.monitor.log(c.frames, c.updates, c.episodes, self.current_lr(), extra, self.guard.best_return)

    def phase_breakdown(self, gradients: int) -> dict[str, float]:
        """Rank 0's CPU ms per gradient in each phase; "wait" is the rest of its CPU time, spent polling for
        messages, so the parts add up to its whole CPU time over the segment."""
        parts = dict(sorted(self.phases.seconds.items()))
        parts["wait"] = time.process_time() - self.cpu_start - sum(parts.values())
        return {name: 1000 * seconds / gradients for name, seconds in parts.items()}

    def summary(self, wall: float, start_digest: str, saved: bool) -> dict:
        c, gradients = self.counters, max(self.gradients, 1)
        # frames/s from the first gradient's arrival to the last one's: neither the workers' start-up nor the
        # wait for them after the budget is in it, nor the first gradient's frames, made before the clock starts
        first_time, first_frame = self.first_gradient or (self.segment_start, self.start_frame)
        return {
            **c.state(),
            "start_frame": self.start_frame,
            "start_params_sha256": start_digest,
            "wall_seconds": wall,
            "trained_seconds": c.trained_seconds + wall,
            "fps": (c.frames - first_frame) / max(self.last_frame_time - first_time, 1e-9),
            "master_cpu_share": (time.process_time() - self.cpu_start) / wall,
            "master_busy_share": self.busy / wall,
            "gradients": self.gradients,
            "master_ms_per_gradient": 1000 * self.busy / gradients,
            "master_cpu_ms_per_gradient": 1000 * self.busy_cpu / gradients,
            "master_cpu_ms_per_gradient_by_phase": self.phase_breakdown(gradients),
            # handling and waiting both: what rank 0 costs a core per gradient
            "master_cpu_ms_per_gradient_all": 1000 * (time.process_time() - self.cpu_start) / gradients,
            "master_wakeups_per_gradient": self.waiter.wakeups / gradients,
            "wake": self.waiter.name,  # poll where --wake doorbell could not be used (a job spanning hosts)
            "lag_mean": self.lag_sum / gradients,
            "lag_max": self.lag_max,
            "params_sha256": checkpoint.params_digest(self.params),
            "rollbacks": self.guard.rollbacks,
            "final_checkpoint_written": saved,
            "stopped_early": self.stopping,
            "worker_failed": self.failed,
            "best_return": self.guard.best_return,
            "mean_return": self.monitor.mean_return(),
        }
