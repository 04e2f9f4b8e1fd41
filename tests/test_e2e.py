"""End to end: a real `mpirun -n 3` trains for a few thousand frames, then a3c.evaluate scores it."""

import json
import subprocess
import sys
from pathlib import Path

import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from a3c.checkpoint import load_model
from a3c.config import worker_seed
from a3c.model import build_model

RUNS = Path(__file__).parents[1] / "runs"
# the reference model has an LSTM; a default run starts from the feed-forward model it replaced
FEED_FORWARD_MODEL = RUNS / "baseline" / "reference-spin12" / "model.pt"

TAGS = {
    "charts/episodic_return", "charts/episodic_length", "charts/fps", "charts/learning_rate",
    "losses/policy_loss", "losses/value_loss", "losses/entropy", "losses/grad_norm",
}  # fmt: skip


def test_train_then_evaluate(mpirun, tmp_path):
    run_dir = tmp_path / "run"
    args = f"--total-frames 2200 --run-dir {run_dir} --log-interval 1 --seed 3 --return-window 1".split()
    result = mpirun(3, "-m", "a3c.train", *args, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "done:" in result.stdout

    cfg, model, state = load_model(run_dir / "checkpoints" / "last.pt")
    assert state["frames"] >= 2200 and state["updates"] > 0
    torch.manual_seed(cfg.seed)  # rank 0 builds the initial network from this seed
    initial = build_model(cfg, tuple(state["obs_shape"]), state["n_actions"])
    assert any(not torch.equal(a, b) for a, b in zip(model.state_dict().values(), initial.state_dict().values()))
    # one of the two workers made at least 1100 of the 2200 frames, so an episode (1000 frames at most) ended
    assert (run_dir / "checkpoints" / "best.pt").exists()

    config = json.loads((run_dir / "config.json").read_text())
    seeds = {"1": worker_seed(3, 1), "2": worker_seed(3, 2)}
    assert config["config"]["total_frames"] == 2200 and config["seeds"]["workers"] == seeds
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["frames"] == state["frames"]
    assert 0 <= summary["master_cpu_share"] <= 1
    phases = summary["master_cpu_ms_per_gradient_by_phase"]
    assert {"check", "step", "account", "reply", "handler", "checkpoint last.pt", "wait"} <= set(phases)
    assert min(phases.values()) >= 0 and phases["step"] > 0
    assert summary["wake"] == "doorbell"  # every rank on this host
    assert summary["master_cpu_ms_per_gradient_all"] >= summary["master_cpu_ms_per_gradient"]

    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0, "histograms": 0})
    events.Reload()
    assert TAGS <= set(events.Tags()["scalars"]), set(events.Tags()["scalars"])
    assert "losses/grad_norm_hist" in events.Tags()["histograms"]
    steps = [e.step for e in events.Scalars("charts/episodic_return")]
    assert steps == sorted(steps) and steps[-1] <= state["frames"]
    documented = (Path(__file__).parents[1] / "docs" / "monitoring.md").read_text()
    written = set(events.Tags()["scalars"]) | set(events.Tags()["histograms"])
    assert not {tag for tag in written if f"`{tag}`" not in documented}, "tags missing from docs/monitoring.md"

    out, video = tmp_path / "eval.json", tmp_path / "video"
    args = f"{run_dir / 'checkpoints' / 'last.pt'} --episodes 2 --json {out} --video {video} --video-episodes 1"
    result = mpirun(2, "-m", "a3c.evaluate", *args.split(), timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    ev = json.loads(out.read_text())
    assert ev["episodes"] == 2 and len(ev["returns"]) == 2 and ev["seed"] == 1_000_000
    assert ev["min"] <= ev["mean"] <= ev["max"] and ev["std"] >= 0
    assert all(-150 < r < 1000 for r in ev["returns"])
    assert "± " in result.stdout
    assert len(list(video.glob("*.mp4"))) == 1

    cmd = [sys.executable, "-m", "a3c.tools.plot", str(run_dir), "--window", "2", "--eval", str(out)]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr
    assert (run_dir / "curve.png").stat().st_size > 0 and out.with_suffix(".png").stat().st_size > 0


def test_on_the_doorbell_rank_0_wakes_a_few_times_a_gradient_where_polling_wakes_tens(mpirun, tmp_path):
    wakeups = {}
    for wake in ("doorbell", "poll"):
        run_dir = tmp_path / wake
        # Polling's wake-ups grow with the time between a worker's messages, the doorbell's do not: they are one
        # a message plus the polls while one is in transit, a fixed cost. Rollouts of 80 steps keep the time
        # between messages long enough that a fast machine (or a slow transport) cannot bring the two close.
        args = f"--total-frames 6400 --n-steps 80 --run-dir {run_dir} --seed 3 --wake {wake} --poll-interval 0.0002"
        args = args.split()
        result = mpirun(3, "-m", "a3c.train", *args, timeout=600)
        assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["wake"] == wake and summary["gradients"] > 10
        wakeups[wake] = summary["master_wakeups_per_gradient"]
    # Polling wakes every 0.2 ms through a rollout of about 100 ms; the doorbell once a message plus its transit.
    assert wakeups["doorbell"] < wakeups["poll"] / 4, wakeups


def test_existing_run_dir_is_not_overwritten(mpirun, tmp_path):
    (tmp_path / "config.json").write_text("{}")
    result = mpirun(2, "-m", "a3c.train", "--run-dir", str(tmp_path), timeout=120)
    assert result.returncode == 2
    assert "already holds a run" in result.stderr and "Traceback" not in result.stderr
    assert (tmp_path / "config.json").read_text() == "{}"


def train_then_score(mpirun, tmp_path, name: str, options: str):
    """800 frames of `./mpirun.sh -n 3 OPTIONS`, then one fast episode of its last.pt scored by a3c.evaluate:
    (config, model, checkpoint) as load_model reads them back."""
    run_dir = tmp_path / name
    args = f"{options} --total-frames 800 --run-dir {run_dir} --log-interval 1 --seed 4".split()
    result = mpirun(3, "-m", "a3c.train", *args, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["rejected_gradients"] == 0 and summary["updates"] > 0
    out = tmp_path / f"{name}.json"
    result = subprocess.run(
        [sys.executable, "-m", "a3c.evaluate", str(run_dir / "checkpoints" / "last.pt"), "--episodes", "1",
         "--json", str(out), "--fast"],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    assert -150 < json.loads(out.read_text())["mean"] < 1000
    return load_model(run_dir / "checkpoints" / "last.pt")


def test_a_beta_policy_trains_and_is_scored_with_continuous_actions(mpirun, tmp_path):
    cfg, model, state = train_then_score(mpirun, tmp_path, "beta", "--policy beta")
    assert cfg.policy == "beta" and state["n_actions"] == 3 and model.actor.out_features == 6


def test_an_lstm_policy_trains_and_is_scored(mpirun, tmp_path):
    cfg, model, _ = train_then_score(mpirun, tmp_path, "lstm", "--recurrent lstm")
    assert cfg.recurrent == "lstm" and model.recurrent and cfg.sil_coef == 1.0  # the default, with its states


def test_a_worker_with_several_envs_sends_one_gradient_for_all(mpirun, tmp_path):
    """One worker, three envs, 3,300 frames: every env reaches the 1,000-frame limit, so three episodes end,
    and each gradient carries up to 3 x 20 agent steps of 4 frames, where one env's carries at most 80."""
    run_dir = tmp_path / "run"
    args = f"--total-frames 3300 --run-dir {run_dir} --envs-per-worker 3 --seed 3 --return-window 1".split()
    result = mpirun(2, "-m", "a3c.train", *args, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["frames"] >= 3300 and summary["episodes"] >= 3
    assert summary["frames"] / summary["gradients"] > 200


def test_self_imitation_starts_once_its_first_episodes_have_ended(mpirun, tmp_path):
    """--sil-coef end to end, one worker with two envs: nothing is sampleable until an episode has ended (at
    the 1,000-frame limit, 2,000 frames in), then every gradient carries a self-imitation term."""
    run_dir = tmp_path / "run"
    args = f"--total-frames 3600 --run-dir {run_dir} --envs-per-worker 2 --sil-coef 1 --sil-capacity 2010"
    result = mpirun(2, "-m", "a3c.train", *args.split(), "--log-interval", "0.5", "--seed", "3", timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    share = [(e.step, e.value) for e in events.Scalars("losses/sil_share")]
    loss = [(e.step, e.value) for e in events.Scalars("losses/sil_loss")]
    assert all(v == 0 for f, v in share if f < 2000) and all(v == 0 for f, v in loss if f < 2000)
    late = [v for f, v in share if f > 2600]
    assert late and all(0 < v <= 1 for v in late)  # new steps start at the top priority: some beat V
    assert all(v > 0 for f, v in loss if f > 2600)


def test_workers_bound_each_step_with_the_lr_rank_0_tags_its_parameters_with(mpirun, tmp_path):
    """--kl-limit end to end: the workers predict rank 0's step with the lr from the parameters' header (a
    missing one would make every prediction NaN or 0) and, at a limit no step meets, scale every gradient."""
    run_dir = tmp_path / "run"
    args = f"--total-frames 2000 --run-dir {run_dir} --kl-limit 1e-12 --kl-target 1e-12 --log-interval 1 --seed 3"
    args = args.split()
    result = mpirun(3, "-m", "a3c.train", *args, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    predicted = [e.value for e in events.Scalars("losses/kl_predicted")]
    scale = [e.value for e in events.Scalars("losses/kl_scale")]
    assert [e.step for e in events.Scalars("losses/kl_scale")] == [
        e.step for e in events.Scalars("losses/kl_predicted")
    ]
    # Late on, --kl-target has brought the lr so low that a step can move a float32 policy by exactly 0: such a
    # step meets even this limit and is not scaled. Every log point whose steps moved it measurably was scaled.
    assert predicted and predicted[0] > 0 and all(0 <= kl < 1 for kl in predicted)
    assert scale[0] < 1 and all(0 < s <= 1 for s in scale)
    assert all(s < 1 for s, kl in zip(scale, predicted) if kl > 1e-9), list(zip(scale, predicted))
    assert all(e.value >= kl for e, kl in zip(events.Scalars("losses/kl_predicted_max"), predicted))
    # --kl-target: at a target no step meets, rank 0's factor on the lr only falls, and the lr logged with it
    factor = [e.value for e in events.Scalars("optimizer/kl_lr_scale")]
    assert factor[-1] < 1.0 and factor == sorted(factor, reverse=True)
    lr = [e.value for e in events.Scalars("charts/learning_rate")]
    assert lr[-1] < 1e-3 * factor[0]


def test_a_run_started_from_a_network_keeps_its_frozen_torso(mpirun, tmp_path):
    """--init-from a shipped model with --freeze conv: a new run (frames from 0, its own config.json) whose
    torso is still the model's, bit for bit, at the end, while the layers after it have trained."""
    from a3c.checkpoint import load

    model = FEED_FORWARD_MODEL
    run_dir = tmp_path / "run"
    args = f"--total-frames 1200 --run-dir {run_dir} --init-from {model} --freeze conv --seed 3".split()
    result = mpirun(3, "-m", "a3c.train", *args, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    start, end = load(model)["model"], load(run_dir / "checkpoints" / "last.pt")
    assert 1200 <= end["frames"] < 10_000  # counted from 0, not from the model's 6 M
    torso = [k for k in start if k.startswith("torso.")]
    assert torso and all(torch.equal(start[k], end["model"][k]) for k in torso)
    assert not torch.equal(start["dense.0.weight"], end["model"]["dense.0.weight"])
    assert json.loads((run_dir / "config.json").read_text())["config"]["init_from"] == str(model)


def test_a_feed_forward_network_starts_an_lstm_run_with_a_silent_cell(mpirun, tmp_path):
    """--init-from the feed-forward model with --recurrent lstm --freeze conv: the run trains its new cell from
    the silent start (all 0 but the forget gate's bias), and the torso stays the model's, bit for bit."""
    from a3c.checkpoint import load

    model = FEED_FORWARD_MODEL
    run_dir = tmp_path / "run"
    args = f"--total-frames 1200 --run-dir {run_dir} --init-from {model} --recurrent lstm --freeze conv --seed 3"
    result = mpirun(3, "-m", "a3c.train", *args.split(), timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    start, end = load(model)["model"], load(run_dir / "checkpoints" / "last.pt")["model"]
    torso = [k for k in start if k.startswith("torso.")]
    assert torso and all(torch.equal(start[k], end[k]) for k in torso)
    assert end["memory.weight_ih"].abs().sum() > 0  # it left the silent start
    assert not torch.equal(start["dense.0.weight"], end["dense.0.weight"])


def test_during_the_critic_warmup_only_the_critic_trains(mpirun, tmp_path):
    """--init-from a shipped model with --critic-warmup past the budget: every weight but the value head's is
    the model's, bit for bit, at the end, and the value head has trained."""
    from a3c.checkpoint import load

    model = FEED_FORWARD_MODEL
    run_dir = tmp_path / "run"
    args = f"--total-frames 1200 --run-dir {run_dir} --init-from {model} --critic-warmup 100000 --seed 3".split()
    result = mpirun(3, "-m", "a3c.train", *args, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    start, end = load(model)["model"], load(run_dir / "checkpoints" / "last.pt")["model"]
    assert all(torch.equal(start[k], end[k]) for k in start if not k.startswith("critic."))
    assert not torch.equal(start["critic.weight"], end["critic.weight"])


def test_init_from_refuses_what_cannot_start_the_run_in_one_line(mpirun, tmp_path):
    model = FEED_FORWARD_MODEL
    for args, message in [
        (["--init-from", str(tmp_path / "nowhere.pt")], "--init-from"),
        (["--init-from", str(model), "--hidden-size", "128"], "holds a network with --hidden-size 256"),
        (["--init-from", str(RUNS / "reference" / "model.pt")], "holds a network with --recurrent lstm"),
        (["--freeze", "conv"], "give --init-from CHECKPOINT"),
    ]:
        run_dir = tmp_path / f"run{len(args)}{len(message)}"
        result = mpirun(2, "-m", "a3c.train", "--run-dir", str(run_dir), *args, timeout=120)
        assert result.returncode == 2 and message in result.stderr, (args, result.stderr[-2000:])
        assert "Traceback" not in result.stderr and not (run_dir / "config.json").exists()


DDQN_TAGS = {
    "losses/td_loss", "q/mean_q", "q/td_error", "q/epsilon", "replay/fill", "replay/ratio", "q/target_age",
    "q/expert_share",
}  # fmt: skip


def test_double_dqn_trains_resumes_and_is_scored_greedy_on_q(mpirun, tmp_path):
    run_dir = tmp_path / "ddqn"
    args = (
        f"--algo ddqn --total-frames 3000 --run-dir {run_dir} --log-interval 1 --seed 5 --learning-starts 100 "
        "--replay-capacity 400 --target-interval 20 --epsilon-frames 4000 --expert-beta 0.5 --expert-frames 1500"
    ).split()
    result = mpirun(3, "-m", "a3c.train", *args, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    # each worker's first 100 steps (400 frames) carry no gradient, then one gradient per 4 steps (16 frames)
    assert summary["rejected_gradients"] == 0 and summary["frames"] >= 3000
    assert 0.5 * (3000 - 800) / 16 < summary["updates"] < summary["gradients"]
    cfg, model, state = load_model(run_dir / "checkpoints" / "last.pt")
    assert cfg.algo == "ddqn" and model.q.out_features == state["n_actions"] == 4

    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    assert DDQN_TAGS <= set(events.Tags()["scalars"]), set(events.Tags()["scalars"])
    assert "losses/policy_loss" not in events.Tags()["scalars"]
    eps = [e.value for e in events.Scalars("q/epsilon")]
    assert eps == sorted(eps, reverse=True) and 1.0 > eps[-1] > 0.05  # linear over 4,000 frames of 3,000
    assert all(0 < e.value <= 1 for e in events.Scalars("replay/fill"))
    share = [e.value for e in events.Scalars("q/expert_share")]
    assert max(share) > 0.1 and share[-1] == 0.0  # the expert's share falls to 0 at 1,500 frames
    documented = (Path(__file__).parents[1] / "docs" / "monitoring.md").read_text()
    assert not {tag for tag in DDQN_TAGS if f"`{tag}`" not in documented}, "tags missing from docs/monitoring.md"

    result = mpirun(3, "-m", "a3c.train", "--resume", str(run_dir), "--total-frames", "4500", timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert load_model(run_dir / "checkpoints" / "last.pt")[2]["frames"] >= 4500

    out = tmp_path / "ddqn.json"
    evaluate = [sys.executable, "-m", "a3c.evaluate", str(run_dir / "checkpoints" / "last.pt"), "--episodes", "1"]
    result = subprocess.run(
        [*evaluate, "--json", str(out), "--fast"], capture_output=True, text=True, timeout=600, check=False
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert -150 < json.loads(out.read_text())["mean"] < 1000
    result = subprocess.run([*evaluate, "--sample"], capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 2 and result.stderr.strip().count("\n") == 0 and "greedy on Q" in result.stderr
