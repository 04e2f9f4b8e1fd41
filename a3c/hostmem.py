"""Whether every host can hold its workers' memories, checked before any of them is built.

With --sil-coef or --algo ddqn each worker keeps a memory of its own past frames (about 0.46 GB at the default
capacity of 50,000 steps). It fills over a run's first minutes, so a host that cannot hold its workers' memories
would run out of memory then, with the run under way. This refuses such a run at its start instead, in one line
that names the option, from what each rank found available on its host as the job began.
"""

from __future__ import annotations

from collections import defaultdict

from a3c.config import ConfigError, flag

# What a rank holds besides a memory: Python, torch, the env, the network and the message buffers.
RANK_BYTES = 400 * 2**20


def available_bytes(meminfo: str = "/proc/meminfo") -> int | None:
    """This host's MemAvailable, or None where the kernel does not report it (not Linux)."""
    try:
        with open(meminfo) as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def sizing_option(cfg) -> str | None:
    """The field that sizes each worker's memory, or None when workers keep none."""
    if cfg.algo == "ddqn":
        return "replay_capacity"
    if cfg.sil_coef:
        return "sil_capacity"
    return None


def slot_bytes(cfg, frame_shape: tuple[int, ...]) -> int:
    """What one stored step of a worker's memory costs (frame_shape: one frame of an observation's stack)."""
    import envs
    from a3c.dqn import ReplayMemory
    from a3c.sil import EpisodeMemory, state_size

    if cfg.algo == "ddqn":
        return ReplayMemory.slot_bytes(frame_shape)
    return EpisodeMemory.slot_bytes(frame_shape, envs.action_shape(cfg.policy), state_size(cfg))


def worker_bytes(cfg, frame_shape: tuple[int, ...]) -> int:
    """What one worker's memory will hold once full."""
    option = sizing_option(cfg)
    if option == "replay_capacity":
        return cfg.replay_capacity * slot_bytes(cfg, frame_shape)
    if option == "sil_capacity":
        per_env = cfg.sil_capacity // cfg.envs_per_worker  # as a3c.sil.SelfImitation splits it
        return cfg.envs_per_worker * per_env * slot_bytes(cfg, frame_shape)
    return 0


def layout(hosts: list[tuple[str, int | None]]):
    """{host: (ranks there, workers there, the least memory its ranks found available)} for the hosts that
    report it."""
    on_host: dict[str, list[tuple[int, int | None]]] = defaultdict(list)
    for rank, (host, available) in enumerate(hosts):
        on_host[host].append((rank, available))
    out = {}
    for host, ranks in on_host.items():
        known = [available for _, available in ranks if available is not None]
        if known:
            out[host] = (len(ranks), sum(rank != 0 for rank, _ in ranks), min(known))
    return out


def fitting_capacity(cfg, frame_shape: tuple[int, ...], hosts, step: int = 1000) -> int | None:
    """The most steps a worker's memory can hold with every host's memories and ranks fitting in what it has,
    a multiple of `step`; None where no host reports its memory."""
    room = [
        (available - ranks * RANK_BYTES) // (workers * slot_bytes(cfg, frame_shape))
        for ranks, workers, available in layout(hosts).values()
        if workers
    ]
    return None if not room else max(0, min(room)) // step * step


def gb(n: int) -> str:
    return f"{n / 1e9:.2f} GB"


def check(cfg, frame_shape: tuple[int, ...], hosts: list[tuple[str, int | None]]) -> None:
    """hosts[r]: (rank r's host name, the bytes it found available there). ConfigError, naming the option, for
    the first host whose ranks would need more than that; hosts that report nothing are not judged."""
    per_worker = worker_bytes(cfg, frame_shape)
    if not per_worker:
        return
    option = sizing_option(cfg)
    for host, (ranks, workers, available) in layout(hosts).items():
        memories, own = workers * per_worker, ranks * RANK_BYTES
        if memories + own > available:
            raise ConfigError(
                f"{flag(option)} {getattr(cfg, option):,}: the {workers} workers on {host} would fill {gb(memories)} "
                f"of memories ({gb(per_worker)} each) beside about {gb(own)} for its {ranks} ranks, and it has "
                f"{gb(available)} available; give a smaller {flag(option)} or fewer workers there"
            )
