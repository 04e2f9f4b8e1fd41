"""A run whose workers' memories would not fit on their host is refused at its start, in one line naming the
option, instead of running out of memory minutes in; a capacity left at its default is cut to fit."""

import json

import pytest

from a3c.config import Config, ConfigError
from a3c.dqn import ReplayMemory
from a3c.hostmem import RANK_BYTES, available_bytes, check, fitting_capacity, worker_bytes
from a3c.sil import EpisodeMemory

FRAME = (96, 96)
GB = 10**9


def test_a_slot_costs_its_frame_and_its_fields():
    # a 96x96 uint8 frame, an int64 action, a float32 reward and three bool flags
    assert ReplayMemory.slot_bytes(FRAME) == 9216 + 8 + 4 + 3 == 9231
    # self-imitation adds a float32 return and a float64 draw weight
    assert EpisodeMemory.slot_bytes(FRAME) == 9231 + 4 + 8
    # the arrays really built hold what was planned
    assert ReplayMemory(10, FRAME, 4).nbytes == 10 * 9231
    memory = EpisodeMemory(10, FRAME, 4, seed=0)
    assert memory.memory.nbytes + memory.returns.nbytes + memory.priority.nbytes == 10 * 9243


def test_what_a_worker_will_hold():
    assert worker_bytes(Config(sil_coef=0.0), FRAME) == 0  # A3C without self-imitation keeps no memory
    assert worker_bytes(Config(sil_coef=1.0), FRAME) == 50_000 * 9243
    # split among its envs as the worker splits it: 50,000 // 3 = 16,666 steps each
    assert worker_bytes(Config(sil_coef=1.0, envs_per_worker=3), FRAME) == 3 * 16_666 * 9243
    assert worker_bytes(Config(algo="ddqn"), FRAME) == 50_000 * 9231
    # a Beta policy stores three float32s (12 bytes) in place of the int64 index (8)
    assert worker_bytes(Config(sil_coef=1.0, policy="beta"), FRAME) == 50_000 * (9243 - 8 + 12)


@pytest.mark.parametrize("policy", ["categorical", "beta"])
def test_memory_is_sized_for_the_actions_the_env_takes(policy):
    # the size is planned before any env exists; the worker then builds its memory from the env's action space
    import envs

    env = envs.make_env_from_config(Config(policy=policy))()
    try:
        assert envs.action_shape(policy) == env.action_space.shape
    finally:
        env.close()


def one_host(workers: int, available) -> list:
    return [("a", available)] * (workers + 1)


def test_sixteen_self_imitation_workers_fit_in_24_gb_and_not_in_8():
    cfg = Config(sil_coef=1.0)
    # 16 * 0.462 GB of memories + 17 ranks * 0.419 GB = 14.5 GB
    need = 16 * 50_000 * 9243 + 17 * RANK_BYTES
    assert 14.4 * GB < need < 14.6 * GB
    check(cfg, FRAME, one_host(16, 24 * 2**30))
    check(cfg, FRAME, one_host(16, need))
    with pytest.raises(ConfigError) as refused:
        check(cfg, FRAME, one_host(16, need - 1))
    message = str(refused.value)
    assert message.startswith(
        "--sil-capacity 50,000: the 16 workers on a would fill 7.39 GB of memories (0.46 GB each)"
    )
    assert "give a smaller --sil-capacity or fewer workers there" in message and "\n" not in message


def test_each_host_is_judged_by_its_own_ranks():
    cfg = Config(algo="ddqn")
    per_worker = 50_000 * 9231
    # rank 0 and 8 workers on a, 8 workers on b: each host needs its own share only
    hosts = [("a", None)] + [("a", 8 * GB)] * 8 + [("b", 8 * GB)] * 8
    assert 8 * per_worker + 9 * RANK_BYTES < 8 * GB
    check(cfg, FRAME, hosts)
    # b alone is short; the message names it and the DDQN option
    hosts = hosts[:9] + [("b", 6 * GB)] * 8
    with pytest.raises(ConfigError, match=r"^--replay-capacity 50,000: the 8 workers on b would fill 3\.69 GB"):
        check(cfg, FRAME, hosts)


def test_no_memory_or_no_reading_is_never_refused():
    check(Config(sil_coef=0.0), FRAME, one_host(64, 0))  # A3C without self-imitation keeps nothing
    check(Config(sil_coef=1.0), FRAME, one_host(64, None))  # a host that does not report is not judged


def test_available_memory_is_read_from_meminfo(tmp_path):
    meminfo = tmp_path / "meminfo"
    meminfo.write_text("MemTotal:       24683772 kB\nMemFree:        17900000 kB\nMemAvailable:   18692096 kB\n")
    assert available_bytes(str(meminfo)) == 18692096 * 1024
    assert available_bytes(str(tmp_path / "none")) is None
    meminfo.write_text("MemTotal: 1 kB\n")
    assert available_bytes(str(meminfo)) is None
    here = available_bytes()
    assert here is None or here > 0


def test_a_run_too_big_for_its_host_stops_before_anything_is_written(mpirun, tmp_path):
    run_dir = tmp_path / "run"
    # 100 M steps a worker is about 0.9 TB each: more than any test machine has
    result = mpirun(3, "-m", "a3c.train", "--sil-coef", "1", "--sil-capacity", "100000000", "--run-dir", str(run_dir))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len([line for line in lines if "error" in line]) == 1, result.stderr
    assert "a3c.train: error: --sil-capacity 100,000,000: the 2 workers on" in result.stderr
    assert "Traceback" not in result.stdout + result.stderr
    assert not run_dir.exists()
    assert list(tmp_path.iterdir()) == []


def test_a_capacity_left_at_its_default_is_cut_to_what_the_host_holds(tmp_path):
    """32 workers on a host with 18 GiB available: (18 GiB - 33 ranks * 400 MiB) / (32 * 9,243 bytes) = 18,548
    steps each, 18,000 in thousands; one given by the user is refused instead."""
    from a3c.train import prepare

    hosts = one_host(32, 18 * 2**30)
    assert (18 * 2**30 - 33 * RANK_BYTES) // (32 * 9243) == 18_548
    assert fitting_capacity(Config(sil_coef=1.0), FRAME, hosts) == 18_000
    cfg, _, _ = prepare(["--run-dir", str(tmp_path / "cut")], world_size=33, hosts=hosts)
    assert cfg.sil_coef == 1.0 and cfg.sil_capacity == 18_000
    saved = json.loads((tmp_path / "cut" / "config.json").read_text())
    assert saved["auto"]["sil_capacity"] == 18_000 and saved["config"]["sil_capacity"] == 18_000
    with pytest.raises(ConfigError, match="^--sil-capacity 50,000: the 32 workers on a would fill"):
        prepare(["--run-dir", str(tmp_path / "given"), "--sil-capacity", "50000"], world_size=33, hosts=hosts)
    # 13 GiB leaves (13 GiB - 33 * 400 MiB) / (32 * 9,243) = 397 steps, too few for a whole episode in each
    # memory: refused, naming the option
    assert fitting_capacity(Config(sil_coef=1.0), FRAME, one_host(32, 13 * 2**30)) == 0
    with pytest.raises(ConfigError, match="^--sil-capacity 50,000: the 32 workers on a"):
        prepare(["--run-dir", str(tmp_path / "small")], world_size=33, hosts=one_host(32, 13 * 2**30))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut"]
    # enough room: the default stands, and nothing is said of it
    cfg, _, _ = prepare(["--run-dir", str(tmp_path / "room")], world_size=5, hosts=one_host(4, 18 * 2**30))
    assert cfg.sil_capacity == 50_000
    assert "sil_capacity" not in json.loads((tmp_path / "room" / "config.json").read_text())["auto"]
