"""How rank 0 turns arriving gradients into updates, in each --mode: one message handler per mode.

async (A3C): each gradient is applied as it arrives and its worker answered at once. sync (A2C): one gradient
from every worker, their mean as one update, the same parameters to all. merge: async, with the gradients
already waiting when rank 0 takes one averaged with it into one update.

A mixin of `Master`, which holds the state these read: the config, the optimizer over the flat parameters, the
links to the workers and the views of their gradients, the counters, and sync mode's `ready` list.
"""

from __future__ import annotations

import torch
from mpi4py import MPI

from a3c import comm
from a3c.optim import set_lr


class Modes:
    def current(self, i: int) -> bool:
        """Worker i's gradient was not computed on parameters that a rollback has since replaced."""
        if self.links[i].version() >= self.counters.rollback_version:
            return True
        self.counters.stale_gradients_dropped += 1
        return False

    def finite(self, i: int) -> bool:
        """A non-finite gradient (its sender checked, comm.GradientMessage.seal) is counted and never applied."""
        if self.links[i].finite():
            return True
        self.counters.rejected_gradients += 1
        return False

    def update(self, grad: torch.Tensor, lr_scale: float = 1.0, answering: int | None = None) -> None:
        """One optimizer step on `grad`. `answering`: the worker the new parameters go to next, whose outbox the
        compiled step can fill as it goes (one pass over the weights fewer than stepping, then copying)."""
        self.trainable.grad = grad[self.frozen :]  # a view of the receive buffer: no copy
        set_lr(self.optimizer, self.current_lr() * lr_scale)
        with self.phases("step"):
            if self.conv_before is None:
                into = self.writable_outbox(answering)
                if self.optimizer.step(out=self.link_outs[into]) if into is not None else self.optimizer.step():
                    self.links[into].holds = self.counters.updates + 1
            else:  # --conv-lr-scale: the optimizer's own step, shortened where it lands on the conv layers
                conv = self.flat[: self.conv_before.numel()]
                self.conv_before.copy_(conv)
                self.optimizer.step()
                conv.sub_(self.conv_before).mul_(self.cfg.conv_lr_scale).add_(self.conv_before)
        self.counters.updates += 1

    def writable_outbox(self, i: int | None) -> int | None:
        """i, if the step may write worker i's next parameters into its outbox: the optimizer can (the compiled
        RMSprop), no send is still reading the buffer, and the frozen weights a step leaves alone are already
        there (they never change in a run, a rollback restoring the same values, so one full copy is enough)."""
        if i is None or not getattr(self.optimizer, "compiled", False):
            return None
        link = self.links[i]
        if self.frozen and link.holds is None:
            return None
        return i if comm.wait(link.sending, self.cfg.poll_interval, give_up=self.past_deadline) else None

    def lag(self, i: int) -> int:
        """Updates applied since worker i's parameters were sent (by other workers, or by rollbacks)."""
        return self.counters.updates - self.links[i].version()

    def apply(self, i: int, lag: int) -> None:
        """Async mode: apply worker i's gradient unless it is stale, scaled by its lag if asked."""
        cfg, c = self.cfg, self.counters
        if not self.links[i].carries_gradient() or not self.current(i):
            return
        if cfg.max_lag and lag > cfg.max_lag:
            c.lag_dropped += 1
        elif self.finite(i):
            if cfg.delay_compensation and lag > 0:
                self.compensate(i)
            scale = 1.0 / lag if cfg.lag_scaling == "inverse" and lag > 1 else 1.0
            c.lag_scaled += int(scale < 1.0)
            self.update(self.link_grads[i], scale, answering=i)

    def compensate(self, i: int) -> None:
        """DC-ASGD: g <- g + lambda * g * g * (w_now - w_sent), in place in the receive buffer. Worker i's send
        buffer still holds w_sent, the weights its gradient was computed on: rank 0 refills it only when it
        answers this gradient."""
        grad, drift = self.link_grads[i], self.drift
        torch.sub(self.flat, torch.from_numpy(self.links[i].outbox.payload), out=drift)
        drift.mul_(grad).mul_(grad).mul_(self.cfg.delay_compensation)
        grad.add_(drift)
        self.counters.delay_compensated += 1

    def apply_round(self, ready: list[int]) -> int:
        """Sync and merge modes: one update from the mean of the ready workers' usable gradients, summed in rank
        order so that the result does not depend on arrival order; returns how many went into it. A round of
        one (merge mode's usual case) is stepped on where its gradient landed, with no copy: the mean of one is
        itself, bit for bit."""
        used = [i for i in ready if self.links[i].carries_gradient() and self.current(i) and self.finite(i)]
        if len(ready) == 1 and used:
            self.update(self.link_grads[used[0]], answering=used[0])
        elif used:
            total = self.mean_grad
            total.copy_(self.link_grads[used[0]])
            for i in used[1:]:
                total.add_(self.link_grads[i])
            total.mul_(1.0 / len(used))
            self.update(total)
        return len(used)

    def on_async(self, i: int, status: MPI.Status, receiving: list) -> None:
        """Apply worker i's gradient and send it fresh parameters at once."""
        receiving[i] = MPI.REQUEST_NULL
        if not self.admit(i, status):
            return
        if self.links[i].requested():  # --gradient-at latest: the current parameters, before the gradient
            self.counters.parameter_requests += 1
            self.reply(i, comm.CMD_TRAIN)
            receiving[i] = self.links[i].listen()
            return
        lag = self.lag(i)
        self.apply(i, lag)
        self.account(self.links[i].inbox, lag)
        self.reply(i, comm.CMD_TRAIN)
        receiving[i] = self.links[i].listen()

    def on_sync(self, i: int, status: MPI.Status, receiving: list) -> None:
        """Collect worker i's gradient; once every live worker's is in, one update and the same parameters to
        all of them."""
        receiving[i] = MPI.REQUEST_NULL
        if self.admit(i, status):
            self.ready.append(i)
        if not self.ready or any(r != MPI.REQUEST_NULL for r in receiving):
            return
        self.round(sorted(self.ready), receiving)
        self.ready.clear()

    def on_merge(self, i: int, status: MPI.Status, receiving: list) -> None:
        """Take worker i's gradient and every other one already waiting, and apply their mean as one update."""
        receiving[i] = MPI.REQUEST_NULL
        batch = [i] if self.admit(i, status) else []
        for j, other in comm.completed(receiving):
            receiving[j] = MPI.REQUEST_NULL
            if self.admit(j, other):
                batch.append(j)
        if batch:
            self.counters.merged_gradients += max(self.round(sorted(batch), receiving) - 1, 0)

    def round(self, ready: list[int], receiving: list) -> int:
        """One update from the mean of these workers' gradients, then the new parameters to each of them;
        returns how many gradients the update used."""
        lags = [self.lag(j) for j in ready]
        used = self.apply_round(ready)
        for j, lag in zip(ready, lags):
            self.account(self.links[j].inbox, lag)
        for j in ready:
            self.reply(j, comm.CMD_TRAIN)
            receiving[j] = self.links[j].listen()
        return used
