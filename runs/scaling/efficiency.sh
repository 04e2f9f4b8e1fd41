#!/bin/bash
# The scaling table and plot: frames to each moving-average target against the worker count, for the old
# default (lr 1e-3 at every worker count), the lr from W ("newdefault": lr 1e-3/sqrt(W-1), self-imitation off)
# and the default until 2026-12-22 ("default": --sil-coef 1 at every worker count, with the lr 1e-3/sqrt(max(W-1, 3)), so
# its runs at 4, 8 and 16 are the sil1 ones and at 2 the sil1-lr5.8e-4 ones). At 2 workers the old default and
# newdefault are the same recipe, so the three committed 2-worker runs of it serve both (lag-w15/w2-plain and
# w15-plain ran a constant lr to a 1.5 M budget, the rest the linear schedule over 6 M; runs/baseline/reference-1h had the
# guard on, which first acted at 1.54 M frames). w15-plain-seed2 is left out: it was stopped at 0.51 M frames,
# before any target. The plot is at 300, 500 and 800; the table has every run. After the
# table, E(W) of every variant once more against newdefault's 2-worker runs (--baseline newdefault): what a
# variant at W workers gives next to the plain recipe at 2. latestlr5.8e-4 is --gradient-at latest with the lr
# 1e-3/sqrt(3) at every worker count (its 2-worker runs took that lr from the default's rule, the others from
# --lr 0.000577); it is the default since 2026-12-22, and "default" the one before it. The plot shows the
# first default, the one until 2026-12-22 and the one since. lstmskip3 is runs/reference/'s options
# (--recurrent lstm --spin-frames 12 --skip-penalty 3, 3.6 M frames), whose moving average counts the short
# episodes a spin ends. Run from the repository root.
B=runs/baseline
S=runs/scaling
RUNS=(
  --run w2-olddefault-seed1=$B/lag-w15/w2-plain --run w2-olddefault-seed2=$B/reference-6M
  --run w2-olddefault-seed3=runs/baseline/reference-1h --run w15-olddefault-seed1=$B/lag-w15/w15-plain
  --run w2-newdefault-seed1=$B/lag-w15/w2-plain --run w2-newdefault-seed2=$B/reference-6M
  --run w2-newdefault-seed3=runs/baseline/reference-1h --run w16-newdefault-seed1=$S/w16-noguard-seed1
  --run w15-lr2.5e-4-seed1=$B/lag-w15/w15-lr2.5e-4 --run w2-advnorm-seed1=$S/w2-advnorm-seed1
  --run w2-lr5e-4-seed1=$S/w2-lr5e-4-seed1
  --run w2-anchor1-seed2=$S/w2-anchor1-seed2 --run w2-anchor1-seed3=$S/w2-anchor1-seed3
  --run w16-anchor1-seed1=$S/w16-anchor1-seed1 --run w16-anchor1-lr5e-4-seed1=$S/w16-anchor1-lr5e-4-seed1
  --run w2-lrreturn400-seed2=$S/w2-lrreturn400-seed2
  --run w2-envs4-seed2=$S/w2-envs4-seed2 --run w2-envs4-seed3=$S/w2-envs4-seed3
  --run w2-kltarget0.001-seed2=$S/w2-kltarget0.001-seed2 --run w2-kltarget0.003-seed2=$S/w2-kltarget0.003-seed2
  --run w16-kltarget0.003const-seed1=$S/w16-kltarget0.003-constant-seed1
  --run w2-kltarget0.001start700-seed2=$S/w2-kltarget0.001-start700-seed2
  --run w2-sil1-seed2=$S/w2-sil1-seed2 --run w2-sil1-seed3=$S/w2-sil1-seed3 --run w16-sil1-seed1=$S/w16-sil1-seed1
  --run w2-sil1-entfloor0.2-seed2=$S/w2-sil1-entfloor0.2-seed2 --run w2-sil0.3-seed3=$S/w2-sil0.3-seed3
  --run w16-sil1-seed2=$S/w16-sil1-seed2 --run w4-sil1-seed1=$S/w4-sil1-seed1 --run w8-sil1-seed1=$S/w8-sil1-seed1
  --run w8-sil1-seed2=$S/w8-sil1-seed2
  --run w2-sil1lr5.8e-4-seed2=$S/w2-sil1-lr5.8e-4-seed2
  --run w2-sil1lr5.8e-4-seed3=$S/w2-sil1-lr5.8e-4-seed3
  --run w2-default-seed2=$S/w2-sil1-lr5.8e-4-seed2 --run w2-default-seed3=$S/w2-sil1-lr5.8e-4-seed3
  --run w2-default-seed4=$S/w2-default-seed4
  --run w4-default-seed1=$S/w4-sil1-seed1
  --run w8-default-seed1=$S/w8-sil1-seed1 --run w8-default-seed2=$S/w8-sil1-seed2
  --run w16-default-seed1=$S/w16-sil1-seed1 --run w16-default-seed2=$S/w16-sil1-seed2
  --run w16-sil1lr4e-4-seed1=$S/w16-sil1-lr4e-4-seed1 --run w16-sil1lr4e-4-seed2=$S/w16-sil1-lr4e-4-seed2
  --run w16-sil1synclr2.3e-3-seed1=$S/w16-sync-lr2.3e-3-seed1
  --run w16-sil1lr3.3e-4-seed1=$S/w16-sil1-lr3.3e-4-seed1
  --run w16-sil1lr5.8e-4-seed1=$S/w16-acting-lr5.8e-4-seed1
  --run w16-latest-seed1=$S/w16-latest-seed1
  --run w16-latestlr5.8e-4-seed1=$S/w16-latest-lr5.8e-4-seed1
  --run w16-latestlr5.8e-4-seed2=$S/w16-latest-lr5.8e-4-seed2 --run w16-latestlr5.8e-4-seed3=$S/w16-latest-lr5.8e-4-seed3
  --run w16-latestlr5.8e-4-seed4=$S/w16-latest-lr5.8e-4-seed4
  --run w2-latestlr5.8e-4-seed2=$S/w2-latest-seed2 --run w2-latestlr5.8e-4-seed3=$S/w2-latest-seed3
  --run w2-latestlr5.8e-4-seed4=$S/w2-latest-seed4
  --run w4-latestlr5.8e-4-seed1=$S/w4-latest-seed1 --run w8-latestlr5.8e-4-seed1=$S/w8-latest-lr5.8e-4-seed1
  --run w4-latestlr5.8e-4-seed2=$S/w4-latest-seed2 --run w8-latestlr5.8e-4-seed2=$S/w8-latest-lr5.8e-4-seed2
  --run w2-graded-seed3=$S/w2-graded-seed3
  --run w2-lstmskip3-seed2=runs/reference --run w2-lstmskip3-seed3=$S/w2-1h-lstm-skip3-seed3
  --run w16-lstmskip3-seed2=$S/w16-lstm-skip3-seed2
)
TARGETS=(--targets 100 200 300 500 700 800 --drop-after 700)
.venv/bin/python -m a3c.tools.efficiency "${RUNS[@]}" "${TARGETS[@]}" --out $S/efficiency.png \
  --plot-variants "olddefault=lr 1e-3 (the first default)" "default=gradients at the acting weights (the default to 2026-12-22)" \
  "latestlr5.8e-4=--gradient-at latest, lr 5.8e-4 (the default since 2026-12-22)" --plot-targets 300 500 800 --baseline newdefault \
  --json $S/efficiency.json "$@"
