"""Sync mode (A2C) and staleness handling in async mode, with real mpirun jobs on tiny budgets."""

import json

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator


def train(mpirun, ranks, run_dir, *options):
    args = ["--total-frames", "1600", "--run-dir", str(run_dir), "--log-interval", "1", *options]
    result = mpirun(ranks, "-m", "a3c.train", *args, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return json.loads((run_dir / "summary.json").read_text())


def test_sync_mode_is_lock_step_and_deterministic(mpirun, tmp_path):
    """Every update averages exactly one gradient from each of the 3 workers, all computed on the current
    parameters (lag 0), and the arrival order cannot change the result: the same seed gives bit-identical
    parameters, another seed does not."""
    first = train(mpirun, 4, tmp_path / "a", "--mode", "sync", "--seed", "5")
    again = train(mpirun, 4, tmp_path / "b", "--mode", "sync", "--seed", "5")
    other = train(mpirun, 4, tmp_path / "c", "--mode", "sync", "--seed", "6")
    assert first["updates"] > 5 and first["gradients"] == 3 * first["updates"]
    assert first["lag_max"] == 0
    assert (again["updates"], again["frames"]) == (first["updates"], first["frames"])
    assert again["params_sha256"] == first["params_sha256"]
    assert other["params_sha256"] != first["params_sha256"]


def test_async_lag_is_measured_and_stale_gradients_dropped(mpirun, tmp_path):
    """4 workers on this machine's 2 cores, each gradient at its acting weights: it arrives ~3 updates late on
    average. --max-lag 1 drops the older ones (their frames still count) and the histogram shows the lags."""
    run_dir = tmp_path / "drop"
    s = train(mpirun, 5, run_dir, "--max-lag", "1", "--gradient-at", "acting")
    assert s["lag_mean"] > 1 and s["lag_max"] > 1
    assert s["lag_dropped"] > 0 and s["updates"] == s["gradients"] - s["lag_dropped"]
    assert s["frames"] >= 1600 and s["lag_scaled"] == 0
    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0, "histograms": 0})
    events.Reload()
    assert "policy/lag_hist" in events.Tags()["histograms"]
    assert events.Scalars("policy/lag_dropped")[-1].value == s["lag_dropped"]


def test_async_lag_scaling_keeps_every_gradient(mpirun, tmp_path):
    s = train(mpirun, 5, tmp_path / "scale", "--lag-scaling", "inverse", "--gradient-at", "acting")
    assert s["updates"] == s["gradients"] and s["lag_dropped"] == 0
    assert 0 < s["lag_scaled"] < s["gradients"]  # lag 0 and 1 keep the full step


@pytest.mark.parametrize("bad", [["--max-lag", "-1"], ["--mode", "lockstep"]])
def test_bad_mode_options_are_one_line(mpirun, tmp_path, bad):
    result = mpirun(3, "-m", "a3c.train", "--run-dir", str(tmp_path / "x"), *bad, timeout=120)
    assert result.returncode != 0 and "error:" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "x").exists()


def test_merge_mode_averages_the_gradients_that_wait_into_one_update(mpirun, tmp_path):
    """4 workers and a rank 0 that looks for messages only every 50 ms: gradients pile up between looks, and
    each look applies all that are waiting as one update. Every gradient is either the one that opened an
    update or merged into it."""
    s = train(mpirun, 5, tmp_path / "merge", "--mode", "merge", "--poll-interval", "0.05")
    assert s["merged_gradients"] > 0 and s["rejected_gradients"] == 0
    assert s["updates"] + s["merged_gradients"] == s["gradients"]
    assert s["frames"] >= 1600


def test_at_the_latest_weights_every_gradient_is_computed_after_a_request_answered_with_them(mpirun, tmp_path):
    """--gradient-at latest: each worker asks for the current weights after its rollout and computes its
    gradient at them, so rank 0 answers one request per gradient; the policy term's truncated importance
    ratios are logged, each a mean of values in (0, 1]."""
    run_dir = tmp_path / "latest"
    s = train(mpirun, 5, run_dir, "--gradient-at", "latest")
    assert s["gradients"] == s["updates"] > 5
    # one request before every gradient; at the budget's end up to one per worker is answered whose gradient
    # then arrives too late to be applied
    assert s["gradients"] <= s["parameter_requests"] <= s["gradients"] + 4
    assert s["frames"] >= 1600 and s["rejected_gradients"] == 0
    events = EventAccumulator(str(run_dir), size_guidance={"scalars": 0})
    events.Reload()
    ratios = [e.value for e in events.Scalars("policy/importance_ratio")]
    assert ratios and all(0 < r <= 1 for r in ratios)
    assert events.Scalars("policy/parameter_requests")[-1].value == s["parameter_requests"]
