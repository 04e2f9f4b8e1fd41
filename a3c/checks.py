"""The rules a Config must satisfy: each refusal is one line that names the option (Config.validate runs them)."""

from __future__ import annotations

import typing
from pathlib import Path
from typing import Literal

from a3c.config import (
    AUTO,
    DEFAULTS,
    LAP_RETURN,
    MAX_ENVS_PER_WORKER,
    MAX_ROAD_CONTRAST,
    Config,
    ConfigError,
    flag,
)

# Options that only one algorithm reads: given to the other, they are refused (check_algo_options).
A3C_ONLY = (
    "n_steps", "envs_per_worker", "entropy_coef", "entropy_target", "anchor_coef", "anchor_horizon",
    "anchor_slack", "kl_limit", "kl_target", "kl_target_start", "critic_warmup", "value_coef", "advantage_clip",
    "value_huber", "advantage_norm", "policy", "torso", "critic_torso_scale", "sil_coef", "sil_batch",
    "sil_capacity", "sil_value_coef", "sil_priority", "gradient_at", "recurrent", "reverse_starts",
    "after_spin",
)  # fmt: skip
DDQN_ONLY = (
    "replay_capacity", "learning_starts", "batch_size", "train_every", "target_interval", "td_steps",
    "epsilon_start", "epsilon_end", "epsilon_frames", "expert_beta", "expert_frames",
)  # fmt: skip


def validate(cfg: Config) -> None:
    """Raise ConfigError naming the first option whose value makes no sense."""
    positive_int = (
        "total_frames",
        "n_steps",
        "envs_per_worker",
        "action_repeat",
        "frame_stack",
        "return_window",
        "hidden_size",
        "replay_capacity",
        "batch_size",
        "train_every",
        "target_interval",
        "td_steps",
        "epsilon_frames",
        "expert_frames",
    )
    for name in positive_int:
        if getattr(cfg, name) < 1:
            raise ConfigError(f"{flag(name)} must be at least 1, got {getattr(cfg, name)}")
    if not 0 <= cfg.lr < float("inf"):
        raise ConfigError(
            f"--lr must be a positive finite number (or 0 to choose it from the worker count), got {cfg.lr}"
        )
    positive = (
        "max_grad_norm", "reward_scale", "checkpoint_interval", "log_interval", "optim_eps", "anchor_horizon",
        "conv_lr_scale",
    )  # fmt: skip
    for name in positive:
        value = getattr(cfg, name)
        if not value > 0 or value == float("inf"):
            raise ConfigError(f"{flag(name)} must be a positive finite number, got {value}")
    for name in (
        "entropy_coef", "value_coef", "poll_interval", "collapse_drop", "update_clip", "entropy_target",
        "delay_compensation", "anchor_coef", "anchor_slack", "value_huber", "advantage_clip", "kl_limit",
        "kl_target", "skip_penalty", "offroad_penalty",
    ):  # fmt: skip
        if not 0 <= getattr(cfg, name) < float("inf"):
            raise ConfigError(f"{flag(name)} must be a finite number >= 0, got {getattr(cfg, name)}")
    if cfg.stall_frames < 0:
        raise ConfigError(f"--stall-frames must be at least 0 (0: off), got {cfg.stall_frames}")
    if cfg.spin_frames < 0:
        raise ConfigError(f"--spin-frames must be at least 0 (0: off), got {cfg.spin_frames}")
    if cfg.after_spin != "end" and not cfg.spin_frames:
        raise ConfigError(f"--after-spin {cfg.after_spin} needs --spin-frames N: without it nothing counts a spin")
    if not 0 <= cfg.reverse_starts < 1:
        raise ConfigError(f"--reverse-starts must be in [0, 1) (0: off), got {cfg.reverse_starts}")
    if not 1 <= cfg.road_contrast <= MAX_ROAD_CONTRAST:
        raise ConfigError(f"--road-contrast must be in [1, {MAX_ROAD_CONTRAST}] (1: off), got {cfg.road_contrast}")
    if cfg.road_contrast != 1 and cfg.colors == "random":
        raise ConfigError("--road-contrast stretches the stock road's grey levels: it needs --colors stock")
    if cfg.freeze != "none" and not cfg.init_from:
        raise ConfigError(f"--freeze {cfg.freeze} keeps --init-from's weights; give --init-from CHECKPOINT")
    if not 0 <= cfg.pixel_center <= 1:
        raise ConfigError(f"--pixel-center must be in [0, 1], got {cfg.pixel_center}")
    if not 0 <= cfg.critic_torso_scale <= 1:
        raise ConfigError(f"--critic-torso-scale must be in [0, 1], got {cfg.critic_torso_scale}")
    if cfg.critic_torso_scale != 1 and cfg.torso == "separate":
        raise ConfigError(
            "--critic-torso-scale scales the value gradient into the shared torso: it needs --torso shared"
        )
    if cfg.freeze != "none" and cfg.conv_lr_scale != 1:
        raise ConfigError("--conv-lr-scale scales a step --freeze conv never takes: give one of them")
    if cfg.freeze != "none" and cfg.torso == "separate":
        raise ConfigError("--freeze conv needs --torso shared (the separate critic torso is not frozen)")
    if cfg.envs_per_worker > MAX_ENVS_PER_WORKER:
        raise ConfigError(f"--envs-per-worker must be at most {MAX_ENVS_PER_WORKER}, got {cfg.envs_per_worker}")
    if not 0 <= cfg.kl_target_start < LAP_RETURN:
        raise ConfigError(f"--kl-target-start must be in [0, {LAP_RETURN:g}), got {cfg.kl_target_start}")
    if cfg.kl_target_start and not cfg.kl_target:
        raise ConfigError("--kl-target-start sets when --kl-target acts, which is off: give --kl-target too")
    if not 0 <= cfg.lr_return_start < LAP_RETURN:
        raise ConfigError(f"--lr-return-start must be in [0, {LAP_RETURN:g}), got {cfg.lr_return_start}")
    if not 0 < cfg.lr_return_floor <= 1:
        raise ConfigError(f"--lr-return-floor must be in (0, 1], got {cfg.lr_return_floor}")
    if not 0 < cfg.gamma <= 1:
        raise ConfigError(f"--gamma must be in (0, 1], got {cfg.gamma}")
    if not 0 <= cfg.gae_lambda <= 1:
        raise ConfigError(f"--gae-lambda must be in [0, 1], got {cfg.gae_lambda}")
    if not 0 <= cfg.rmsprop_alpha < 1:
        raise ConfigError(f"--rmsprop-alpha must be in [0, 1), got {cfg.rmsprop_alpha}")
    if cfg.entropy_target and cfg.entropy_coef == 0:
        raise ConfigError("--entropy-target adapts --entropy-coef from where it starts; it cannot start at 0")
    if not cfg.anchor_coef:
        for name in ("anchor_slack", "anchor_horizon"):
            if getattr(cfg, name) != DEFAULTS[name]:
                raise ConfigError(f"{flag(name)} shapes the anchor's pull, which is off: give --anchor-coef too")
    if cfg.update_clip and cfg.optimizer != "rmsprop":
        raise ConfigError(f"--update-clip bounds RMSProp's step; it does nothing with --optimizer {cfg.optimizer}")
    for name in ("kl_limit", "kl_target"):
        if getattr(cfg, name) and cfg.optimizer != "rmsprop":
            raise ConfigError(f"{flag(name)} predicts RMSProp's step; it cannot with --optimizer {cfg.optimizer}")
    if cfg.seed < 0:
        raise ConfigError(f"--seed must be >= 0, got {cfg.seed}")
    if cfg.max_lag < 0:
        raise ConfigError(f"--max-lag must be >= 0 (0 keeps every gradient), got {cfg.max_lag}")
    for name, off in (("max_lag", 0), ("lag_scaling", "none"), ("delay_compensation", 0.0), ("gradient_at", "acting")):
        if cfg.mode != "async" and getattr(cfg, name) not in (off, DEFAULTS[name]):
            raise ConfigError(f"{flag(name)} applies to --mode async only, not --mode {cfg.mode}")
    check_algo_options(cfg)
    check_sil_options(cfg)
    check_recurrent_options(cfg)
    if cfg.critic_warmup < 0:
        raise ConfigError(f"--critic-warmup must be >= 0 frames, got {cfg.critic_warmup}")
    if cfg.max_rollbacks < 0:
        raise ConfigError(f"--max-rollbacks must be >= 0, got {cfg.max_rollbacks}")
    if cfg.resume and cfg.run_dir and Path(cfg.run_dir).resolve() != Path(cfg.resume).resolve():
        raise ConfigError(f"--run-dir {cfg.run_dir} and --resume {cfg.resume} name different folders")
    check_choices(cfg)


def check_recurrent_options(cfg: Config) -> None:
    """The options that read the network one observation at a time, with no state to carry: refused with an
    LSTM, whose output depends on the episode so far."""
    if cfg.recurrent == "none":
        return
    if cfg.torso == "separate":
        raise ConfigError(f"--recurrent {cfg.recurrent} carries the shared features' state: it needs --torso shared")
    # an anchor's or the trust region's observations come without the state they were acted in
    for name in ("anchor_coef", "kl_limit", "kl_target"):
        if getattr(cfg, name) > 0:
            raise ConfigError(f"{flag(name)} reads single observations without their state: not with --recurrent")


def check_sil_options(cfg: Config) -> None:
    if cfg.sil_coef < 0 and cfg.sil_coef != AUTO:
        raise ConfigError(
            f"--sil-coef must be >= 0 (0 is off), or -1 to choose it from the worker count, got {cfg.sil_coef}"
        )
    if not cfg.sil_coef:
        for name in ("sil_batch", "sil_capacity", "sil_value_coef", "sil_priority"):
            if getattr(cfg, name) != DEFAULTS[name]:
                raise ConfigError(f"{flag(name)} shapes self-imitation, which is off: give --sil-coef too")
        return
    if cfg.sil_batch < 1:
        raise ConfigError(f"--sil-batch must be >= 1, got {cfg.sil_batch}")
    # a whole episode (at most 1,000 agent steps) and its stacks must fit in each env's share
    if cfg.sil_capacity // cfg.envs_per_worker < 1000 + cfg.frame_stack:
        raise ConfigError(
            f"--sil-capacity must give each of the {cfg.envs_per_worker} envs at least "
            f"{1000 + cfg.frame_stack} steps, got {cfg.sil_capacity}"
        )
    for name in ("sil_value_coef", "sil_priority"):
        if getattr(cfg, name) < 0:
            raise ConfigError(f"{flag(name)} must be >= 0, got {getattr(cfg, name)}")


def check_algo_options(cfg: Config) -> None:
    """Refuse an option of the other algorithm (one set away from its default), and DDQN's own bounds."""
    others = DDQN_ONLY if cfg.algo == "a3c" else A3C_ONLY
    for name in others:
        # a DDQN run's config from before self-imitation's weight was chosen from W says 0, the default then
        if getattr(cfg, name) != DEFAULTS[name] and not (name == "sil_coef" and cfg.sil_coef == 0):
            raise ConfigError(
                f"{flag(name)} is an option of --algo {'ddqn' if cfg.algo == 'a3c' else 'a3c'}, not of --algo {cfg.algo}"
            )
    if cfg.algo != "ddqn":
        return
    if not cfg.expert_beta and cfg.expert_frames != DEFAULTS["expert_frames"]:
        raise ConfigError("--expert-frames sets how long --expert-beta lasts, which is off: give --expert-beta too")
    for name in ("epsilon_start", "epsilon_end", "expert_beta"):
        if not 0 <= getattr(cfg, name) <= 1:
            raise ConfigError(f"{flag(name)} is a probability, in [0, 1]; got {getattr(cfg, name)}")
    if cfg.learning_starts < cfg.batch_size:
        raise ConfigError(
            f"--learning-starts must be at least --batch-size ({cfg.batch_size}) steps, got {cfg.learning_starts}"
        )
    if cfg.replay_capacity < cfg.learning_starts + cfg.frame_stack + cfg.td_steps:
        raise ConfigError(
            f"--replay-capacity must hold --learning-starts ({cfg.learning_starts}) steps and a stack and "
            f"target more, got {cfg.replay_capacity}"
        )


def check_choices(options) -> None:
    """Raise ConfigError for the first Literal-typed field of the dataclass `options` whose value is not one of
    its choices (argparse checks the CLI; this checks a config read back from a file or a message)."""
    for name, hint in typing.get_type_hints(type(options)).items():
        if typing.get_origin(hint) is Literal and getattr(options, name) not in typing.get_args(hint):
            choices = ", ".join(typing.get_args(hint))
            raise ConfigError(f"{flag(name)} must be one of {choices}, got {getattr(options, name)!r}")
