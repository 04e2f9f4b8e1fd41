"""One dataclass drives the CLI; nonsense is refused before any rank starts, in one line naming the option."""

import dataclasses
import json
import subprocess
import sys

import pytest
from conftest import ROOT

from a3c.config import (
    Config,
    ConfigError,
    build_parser,
    field_docs,
    given_options,
    parse_args,
    worker_seed,
)
from a3c.rundir import check_run_dir, resumed_config, write_config


def test_every_field_has_a_docstring_and_a_flag():
    docs = field_docs()
    help_text = build_parser().format_help()
    for f in dataclasses.fields(Config):
        assert docs.get(f.name), f"{f.name} has no docstring"
        assert "--" + f.name.replace("_", "-") in help_text


def test_cli_sets_fields():
    cfg = parse_args(["--gamma", "0.9", "--n-steps", "5", "--optimizer", "adam", "--lr", "3e-4"])
    assert (cfg.gamma, cfg.n_steps, cfg.optimizer, cfg.lr) == (0.9, 5, "adam", 3e-4)
    assert parse_args([]) == Config()


@pytest.mark.parametrize(
    "argv, option",
    [
        (["--gamma", "1.5"], "--gamma"),
        (["--gamma", "0"], "--gamma"),
        (["--n-steps", "0"], "--n-steps"),
        (["--lr", "-1e-3"], "--lr"),
        (["--lr", "nan"], "--lr"),
        (["--total-frames", "0"], "--total-frames"),
        (["--max-grad-norm", "0"], "--max-grad-norm"),
        (["--entropy-coef", "-0.1"], "--entropy-coef"),
        (["--action-repeat", "0"], "--action-repeat"),
        (["--checkpoint-interval", "-5"], "--checkpoint-interval"),
        (["--anchor-coef", "-1"], "--anchor-coef"),
        (["--anchor-coef", "1", "--anchor-horizon", "0"], "--anchor-horizon"),
        (["--anchor-coef", "1", "--anchor-horizon", "inf"], "--anchor-horizon"),
        (["--anchor-coef", "1", "--anchor-slack", "-0.1"], "--anchor-slack"),
        (["--envs-per-worker", "0"], "--envs-per-worker"),
        (["--stall-frames", "-1"], "--stall-frames"),
        (["--spin-frames", "-1"], "--spin-frames"),
        (["--skip-penalty", "-1"], "--skip-penalty"),
        (["--skip-penalty", "nan"], "--skip-penalty"),
        (["--offroad-penalty", "-0.5"], "--offroad-penalty"),
        (["--gae-lambda", "1.5"], "--gae-lambda"),
        (["--reverse-starts", "1"], "--reverse-starts"),
        (["--reverse-starts", "-0.1"], "--reverse-starts"),
        (["--reverse-starts", "0.2", "--algo", "ddqn"], "--reverse-starts"),
        (["--after-spin", "drive-on"], "--after-spin drive-on needs --spin-frames"),
        (["--after-spin", "drive-on", "--spin-frames", "12", "--algo", "ddqn"], "--after-spin"),
        (["--road-contrast", "0.5"], "--road-contrast"),
        (["--road-contrast", "13"], "--road-contrast"),
        (["--road-contrast", "nan"], "--road-contrast"),
        (["--road-contrast", "8", "--colors", "random"], "--road-contrast"),
        (["--recurrent", "lstm", "--torso", "separate"], "--recurrent"),
        (["--recurrent", "lstm", "--anchor-coef", "1"], "--anchor-coef"),
        (["--recurrent", "lstm", "--kl-limit", "0.01"], "--kl-limit"),
        (["--recurrent", "lstm", "--algo", "ddqn"], "--recurrent"),
        (["--envs-per-worker", "17"], "--envs-per-worker"),
        (["--lr-return-start", "1000"], "--lr-return-start"),
        (["--lr-return-start", "-1"], "--lr-return-start"),
        (["--lr-return-floor", "0"], "--lr-return-floor"),
        (["--lr-return-floor", "1.5"], "--lr-return-floor"),
        (["--conv-lr-scale", "0"], "--conv-lr-scale"),
        (["--conv-lr-scale", "inf"], "--conv-lr-scale"),
        (["--conv-lr-scale", "0.5", "--init-from", "x.pt", "--freeze", "conv"], "--conv-lr-scale"),
        (["--pixel-center", "-0.5"], "--pixel-center"),
        (["--pixel-center", "nan"], "--pixel-center"),
        (["--critic-torso-scale", "1.5"], "--critic-torso-scale"),
        (["--critic-torso-scale", "-0.1"], "--critic-torso-scale"),
        (["--critic-torso-scale", "nan"], "--critic-torso-scale"),
        (["--critic-torso-scale", "0.5", "--torso", "separate"], "--critic-torso-scale"),
        (["--algo", "ddqn", "--critic-torso-scale", "0.5"], "--critic-torso-scale"),
        (["--algo", "ddqn", "--gradient-at", "latest"], "--gradient-at"),
    ],
)
def test_nonsense_is_refused_naming_the_option(argv, option):
    with pytest.raises(ConfigError, match=option):
        parse_args(argv)


def test_config_json_records_config_and_seeds(tmp_path):
    write_config(Config(seed=7), tmp_path, world_size=3)
    data = json.loads((tmp_path / "config.json").read_text())
    assert data["config"]["seed"] == 7
    assert data["seeds"] == {"master": 7, "workers": {"1": worker_seed(7, 1), "2": worker_seed(7, 2)}}


def run(*cmd):
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)


def test_launcher_refuses_bad_value_in_one_line():
    result = run("bash", "mpirun.sh", "--gamma", "1.5")
    assert result.returncode == 2
    assert result.stderr.strip() == "a3c.train: error: --gamma must be in (0, 1], got 1.5"
    assert "Traceback" not in result.stdout + result.stderr


def test_launcher_refuses_bad_rank_count_and_unknown_option():
    result = run("bash", "mpirun.sh", "-n", "1")
    assert result.returncode == 2 and "-n must be" in result.stderr
    result = run(sys.executable, "-m", "a3c.rundir", "--no-such-option")
    assert result.returncode == 2 and "unrecognized arguments" in result.stderr


def test_help_lists_docstrings():
    result = run("bash", "mpirun.sh", "--help")
    assert result.returncode == 0
    assert "discount factor per agent step" in result.stdout


def test_existing_run_dir_is_refused(tmp_path):
    write_config(Config(), tmp_path, world_size=2)
    result = run(sys.executable, "-m", "a3c.rundir", "--run-dir", str(tmp_path))
    assert result.returncode == 2 and "already holds a run" in result.stderr


def test_given_options_are_only_those_on_the_command_line():
    assert given_options(["--lr", "3e-4", "--resume", "runs/x"]) == {"lr": 3e-4, "resume": "runs/x"}
    assert given_options([]) == {}


def test_resume_keeps_the_saved_config_and_records_what_changed(tmp_path):
    write_config(Config(lr=5e-4, total_frames=1000, hidden_size=64), tmp_path, world_size=3)
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "last.pt").write_bytes(b"")
    cfg, changes = resumed_config(tmp_path, {"total_frames": 5000, "lr": 5e-4, "resume": str(tmp_path)})
    assert cfg.lr == 5e-4 and cfg.hidden_size == 64 and cfg.total_frames == 5000
    assert cfg.resume == cfg.run_dir == str(tmp_path)
    assert changes == {"total_frames": {"was": 1000, "now": 5000}}  # lr was given but did not change
    with pytest.raises(ConfigError, match="--frame-stack cannot change on --resume"):
        resumed_config(tmp_path, {"frame_stack": 2})
    with pytest.raises(ConfigError, match="--recurrent cannot change on --resume"):
        resumed_config(tmp_path, {"recurrent": "lstm"})
    with pytest.raises(ConfigError, match="--road-contrast cannot change on --resume"):
        resumed_config(tmp_path, {"road_contrast": 8.0})
    write_config(cfg, tmp_path, world_size=3, resumed_at=700, changes=changes)
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["config"]["total_frames"] == 5000 and saved["resumes"][0]["frames"] == 700
    assert saved["resumes"][0]["seeds"] == {"1": worker_seed(1, 1, 700), "2": worker_seed(1, 2, 700)}
    assert worker_seed(1, 1, 700) != worker_seed(1, 1)  # a resumed run does not replay its first episodes


def test_one_rank_is_a_clear_refusal(mpirun):
    result = mpirun(1, "-m", "a3c.train", "--total-frames", "100", timeout=120)
    assert result.returncode == 2 and "needs at least 2 MPI ranks" in result.stderr
    assert "Traceback" not in result.stderr + result.stdout


def test_launcher_refuses_a_bad_restart_count():
    result = run("bash", "mpirun.sh", "--max-restarts", "many")
    assert result.returncode == 2 and "--max-restarts must be a whole number" in result.stderr


@pytest.mark.parametrize(
    "workers, plain_lr, sil_lr",
    [(1, 1e-3, 1e-3 / 3**0.5), (2, 1e-3, 1e-3 / 3**0.5), (3, 1e-3 / 2**0.5, 1e-3 / 3**0.5),
     (4, 1e-3 / 3**0.5, 1e-3 / 3**0.5), (5, 5e-4, 5e-4), (10, 1e-3 / 3, 1e-3 / 3), (17, 2.5e-4, 2.5e-4),
     (65, 1.25e-4, 1.25e-4)],
)  # fmt: skip
def test_the_options_left_to_the_worker_count_follow_it(workers, plain_lr, sil_lr):
    # Gradients at the acting weights: lr 1e-3 / sqrt(W - 1), never above 1e-3: by hand, sqrt(4) = 2,
    # sqrt(9) = 3, sqrt(16) = 4, sqrt(64) = 8; self-imitation at weight 1 at every worker count, and with it
    # the lag counts as at least 3 (the lr of 4 workers, 1e-3 / sqrt(3) = 5.77e-4)
    from a3c.auto import auto_settings

    acting = Config(gradient_at="acting")
    assert auto_settings(acting, workers) == {"lr": pytest.approx(sil_lr), "sil_coef": 1.0}
    assert auto_settings(Config(lr=7e-4, sil_coef=0.0, gradient_at="acting"), workers) == {}  # never replaced
    assert auto_settings(Config(sil_coef=0.5, gradient_at="acting"), workers) == {"lr": pytest.approx(sil_lr)}
    plain = {"lr": pytest.approx(plain_lr)}
    assert auto_settings(Config(sil_coef=0.0, gradient_at="acting"), workers) == plain  # the plain recipe
    assert auto_settings(Config(lr=7e-4, gradient_at="acting"), workers) == {"sil_coef": 1.0}
    # The default computes each gradient at the latest weights, and with self-imitation its lr is then 4
    # workers' at any worker count: 1e-3 / sqrt(3)
    latest = {"gradient_at": "latest", "sil_coef": 1.0}
    assert auto_settings(Config(), workers) == {**latest, "lr": pytest.approx(1e-3 / 3**0.5)}
    assert auto_settings(Config(lr=7e-4), workers) == latest
    assert auto_settings(Config(gradient_at="latest", sil_coef=0.5), workers) == {"lr": pytest.approx(1e-3 / 3**0.5)}
    # without self-imitation it keeps the worker count's rule, the one measured without it
    assert auto_settings(Config(sil_coef=0.0), workers) == {"gradient_at": "latest", **plain}
    # lock-step gradients are all computed at the current weights already
    assert auto_settings(Config(mode="sync"), workers) == {
        "gradient_at": "acting", "lr": pytest.approx(sil_lr), "sil_coef": 1.0
    }  # fmt: skip
    # a Beta policy's continuous actions do not fit the memory; Double DQN has no self-imitation nor gradient
    # at the latest weights, and its workers never read either option
    assert auto_settings(Config(policy="beta"), workers) == {"gradient_at": "latest", **plain, "sil_coef": 0.0}
    assert auto_settings(Config(algo="ddqn"), workers) == {"lr": pytest.approx(plain_lr / 10)}


def test_the_console_line_names_each_choice_as_its_option_would_be_given():
    from a3c.auto import describe_auto

    chosen = {"gradient_at": "latest", "lr": 1e-3 / 3**0.5, "sil_capacity": 20_000, "sil_coef": 1.0}
    assert describe_auto(chosen, 16) == (
        "chosen for 16 workers: --gradient-at latest, --lr 0.000577, --sil-capacity 20,000, --sil-coef 1"
        " (give the option to set it yourself)"
    )


def test_a_run_records_what_was_chosen_for_its_worker_count(tmp_path):
    from a3c.train import prepare

    cfg, _, _ = prepare(["--run-dir", str(tmp_path / "auto")], world_size=18)  # 17 workers
    data = json.loads((tmp_path / "auto" / "config.json").read_text())
    assert cfg.lr == pytest.approx(1e-3 / 3**0.5) and data["config"]["lr"] == cfg.lr
    assert cfg.sil_coef == 1.0 and data["config"]["sil_coef"] == 1.0
    assert cfg.gradient_at == "latest" and data["config"]["gradient_at"] == "latest"
    assert data["auto"] == {"gradient_at": "latest", "lr": cfg.lr, "sil_coef": 1.0}
    cfg, _, _ = prepare(["--run-dir", str(tmp_path / "acting"), "--gradient-at", "acting"], world_size=18)
    assert cfg.lr == pytest.approx(2.5e-4) and cfg.gradient_at == "acting"  # 1e-3 / sqrt(16)
    given = ["--lr", "1e-3", "--sil-coef", "0", "--gradient-at", "acting"]
    cfg, _, _ = prepare(["--run-dir", str(tmp_path / "given"), *given], world_size=17)
    data = json.loads((tmp_path / "given" / "config.json").read_text())
    assert cfg.lr == 1e-3 and cfg.sil_coef == 0.0 and data["auto"] == {}
    # 2 workers get self-imitation too, and an lr no higher than 4 workers'
    cfg, _, _ = prepare(["--run-dir", str(tmp_path / "two")], world_size=3)
    assert cfg.sil_coef == 1.0 and cfg.lr == pytest.approx(1e-3 / 3**0.5)
    # an option that shapes self-imitation, where the choice turns it off, is refused before any folder
    with pytest.raises(ConfigError, match="--sil-batch shapes self-imitation, which is off"):
        prepare(["--run-dir", str(tmp_path / "beta"), "--sil-batch", "16", "--policy", "beta"], world_size=3)
    assert not (tmp_path / "beta").exists()


def test_a_double_dqn_run_saved_before_self_imitation_was_chosen_still_resumes(tmp_path):
    """Its config.json says --sil-coef 0, the default then; that is no A3C option given to DDQN."""
    saved = Config(algo="ddqn", lr=1e-4).to_dict() | {"sil_coef": 0.0}
    assert Config.from_dict(saved).validate().sil_coef == 0.0
    with pytest.raises(ConfigError, match="--sil-coef is an option of --algo a3c"):
        Config.from_dict(saved | {"sil_coef": 0.3}).validate()


def test_update_clip_is_refused_with_adam():
    with pytest.raises(ConfigError, match="--update-clip"):
        Config(optimizer="adam", update_clip=2.0).validate()
    with pytest.raises(ConfigError, match="--update-clip"):
        Config(update_clip=-1.0).validate()


def test_training_seeds_never_meet_the_test_seeds():
    """The old rule, seed + 10,000 * rank + resume step, gave a run resumed at 989,999 frames the seed
    1,000,000: a3c.evaluate's first test episode. Training seeds now sit at or above 2**31, test seeds below."""
    from a3c.evaluate import DEFAULT_SEED, parse_args

    test_block = range(DEFAULT_SEED, DEFAULT_SEED + 100)
    seeds = {
        worker_seed(seed, rank, step, restart)
        for seed in (0, 1, 2)
        for rank in range(1, 65)
        for step in (0, 989_999, 990_000, *range(1_000, 2_000_000, 99_991))
        for restart in (0, 1)
    }
    assert not seeds & set(test_block)
    assert min(seeds) >= 2**31 and max(seeds) < 2**32
    assert len(seeds) == 3 * 64 * (3 + len(range(1_000, 2_000_000, 99_991))) * 2  # no two ranks or resumes share one
    assert parse_args(["x.pt", "--seed", str(2**31 - 100)]).seed == 2**31 - 100
    with pytest.raises(SystemExit):
        parse_args(["x.pt", "--seed", str(2**31 - 99)])  # its 100th episode would use a training seed


def test_a_run_dir_that_cannot_be_created_is_refused_before_any_rank_starts(tmp_path):
    result = run("bash", "mpirun.sh", "--run-dir", "/proc/nope/run")
    assert result.returncode == 2
    assert result.stderr.strip().startswith("a3c.train: error: --run-dir /proc/nope/run cannot be created")
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stdout + result.stderr
    (tmp_path / "file").write_text("")
    with pytest.raises(ConfigError, match="--run-dir .* cannot be created"):
        check_run_dir(tmp_path / "file" / "run")
    check_run_dir(tmp_path / "a" / "b" / "run")  # can be made: accepted, and nothing is left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_options_renamed_since_keep_their_old_names():
    """--total-steps counted frames under a name that said steps; it is --total-frames now, and the old flag
    and an old config.json's key still mean it."""
    assert parse_args(["--total-steps", "1234"]).total_frames == 1234
    assert parse_args(["--total-frames", "1234"]).total_frames == 1234
    saved = Config().to_dict()
    saved["total_steps"] = saved.pop("total_frames") + 1
    assert Config.from_dict(saved).total_frames == Config().total_frames + 1


@pytest.mark.parametrize("mode", ["sync", "merge"])
@pytest.mark.parametrize(
    "option",
    [["--max-lag", "2"], ["--lag-scaling", "inverse"], ["--delay-compensation", "0.5"], ["--gradient-at", "latest"]],
)
def test_the_async_only_options_are_refused_with_the_other_modes(mode, option):
    result = subprocess.run(
        [sys.executable, "-m", "a3c.rundir", "--mode", mode, *option], capture_output=True, text=True, check=False
    )
    assert result.returncode == 2
    assert result.stderr.strip() == f"a3c.train: error: {option[0]} applies to --mode async only, not --mode {mode}"


def test_the_scaling_benchmarks_lone_workers_imitate_as_the_trainer_would():
    """a3c.bench.scaling compares N workers alone with the trainer at N: both must run the same loss."""
    from a3c.bench.scaling import sil_weight

    assert sil_weight(1, []) == 1.0 and sil_weight(2, []) == 1.0 and sil_weight(15, []) == 1.0
    assert sil_weight(15, ["--sil-coef", "0"]) == 0.0 and sil_weight(2, ["--sil-coef", "0.5"]) == 0.5
    assert sil_weight(15, ["--policy", "beta"]) == 0.0
