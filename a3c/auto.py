"""The settings chosen from the worker count W, for the options left to it (--lr 0, --sil-coef -1): an option
given always wins. ./mpirun.sh prints the choice and config.json keeps it under "auto"."""

from __future__ import annotations

from a3c.config import AUTO, Config, flag

# The learning rate 2 workers train well with (runs/baseline/reference-1h), and what it becomes for W workers. A gradient
# computed while W - 1 others were applied is stale by about W - 1 steps of this size, so the step shrinks as
# the lag grows. The square root, not 1/lag, because 1/lag measured slower than the full step at 15 workers,
# and 1e-3 / sqrt(14) ~ 2.7e-4 is where the measured optimum at 15 workers lay (runs/baseline/lag-w15).
BASE_LR = 1e-3
# Double DQN's, by the same rule: about the lr DQN implementations step a minibatch of 32 with.
BASE_LR_DDQN = 1e-4


# Self-imitation for W workers. At 16, with 15 gradients of lag, --sil-coef 1 was the one recipe measured to
# reach a moving average of 800 (the plain one stalled under 500). At 2, at lr 1e-3, it removed the falls but
# reached 800 0.7-1.3 M frames later than the plain recipe with the guard; at the lr 4 workers run with,
# 1e-3/sqrt(3), it removed them and reached 800 and scored about as the plain recipe did (runs/EXPERIMENTS.md,
# "--sil-coef", "the 4-worker lr").
# So it is on at every worker count, at the weight measured at 16, and with it the lr never rises above 4
# workers' (SIL_LAG_FLOOR gradients of lag).
SIL_COEF = 1.0
SIL_LAG_FLOOR = 3

# Where the gradient is computed. At the latest weights its lag is only the updates applied during its own
# backward pass, measured at about 0.3 (W - 1) on 2 cores (4.2 at 16 workers), and the 16-worker runs reached 800
# at the lr 2 workers train with, where the W rule's lr stalled (runs/EXPERIMENTS.md, "--gradient-at latest").
# So with it and self-imitation the lr is 2 workers' at every worker count.
GRADIENT_AT = "latest"


def auto_settings(cfg: Config, workers: int) -> dict:
    """The values chosen from the worker count for the options left to it (lr 0, sil_coef -1, gradient_at auto):
    {field: value}."""
    chosen = {}
    sil, at = cfg.sil_coef, cfg.gradient_at
    if cfg.sil_coef == AUTO and cfg.algo == "a3c":
        sil = chosen["sil_coef"] = SIL_COEF if cfg.policy == "categorical" else 0.0
    if cfg.gradient_at == "auto" and cfg.algo == "a3c":  # Double DQN's workers never read it
        at = chosen["gradient_at"] = GRADIENT_AT if cfg.mode == "async" else "acting"
    if cfg.lr == 0:
        floor = SIL_LAG_FLOOR if cfg.algo == "a3c" and sil > 0 else 1
        lag = floor if at == "latest" and sil > 0 else max(workers - 1, floor)
        chosen["lr"] = (BASE_LR_DDQN if cfg.algo == "ddqn" else BASE_LR) / lag**0.5
    return dict(sorted(chosen.items()))


def describe_auto(chosen: dict, workers: int) -> str:
    def shown(v) -> str:
        return v if isinstance(v, str) else f"{v:,}" if isinstance(v, int) else f"{v:.3g}"

    settings = ", ".join(f"{flag(k)} {shown(v)}" for k, v in chosen.items())
    return f"chosen for {workers} workers: {settings} (give the option to set it yourself)"
