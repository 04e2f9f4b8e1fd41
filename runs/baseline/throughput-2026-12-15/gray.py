import time

import numpy as np

rng = np.random.default_rng(0)
obs = rng.integers(0, 256, (96, 96, 3), dtype=np.uint8)
W = np.array([0.2125, 0.7154, 0.0721])


def ref(o):
    return np.sum(np.multiply(o, W), axis=-1).astype(np.uint8)


T = [np.arange(256) * w for w in W]


def lut(o):
    return (T[0][o[..., 0]] + T[1][o[..., 1]] + T[2][o[..., 2]]).astype(np.uint8)


TR = T[0]
TG = T[1]
TB = T[2]


def lut2(o):
    s = np.take(TR, o[..., 0])
    s += np.take(TG, o[..., 1])
    s += np.take(TB, o[..., 2])
    return s.astype(np.uint8)


# exhaustive identity check
allc = (
    np.stack(np.meshgrid(np.arange(256), np.arange(256), np.arange(256), indexing="ij"), -1)
    .reshape(4096, 4096, 3)
    .astype(np.uint8)
)
print("identical lut", np.array_equal(ref(allc), lut(allc)), np.array_equal(ref(allc), lut2(allc)))
for f in (ref, lut, lut2):
    t = time.perf_counter()
    for _ in range(2000):
        f(obs)
    print(f.__name__, (time.perf_counter() - t) / 2000 * 1e3, "ms")
