/* Rank 0's RMSprop step in one pass over memory.
 *
 * torch's step is five vector operations, each a full pass over the ~0.8 M parameters (square average
 * scaled, then accumulated, square root, plus eps, then the division into the weights): about 13 streams of
 * 3.3 MB. Fused, it is 5 (read gradient, square average and weights; write the last two), which is what
 * bounds the step. The arithmetic is torch's, in torch's order, in float32; compiled without FMA
 * contraction or fast-math, so every result is rounded where torch rounds it. The one difference is
 * sqrtf, which is correctly rounded here and is not in torch's vectorised kernels (one ulp on ~0.7% of
 * elements on AVX-512): this step gives the same bits on every machine, torch's does not.
 */
#include <math.h>
#include <stddef.h>

/* clip > 0 bounds each element's step g / (sqrt(s) + eps) to [-clip, clip] (in units of lr) and returns how
 * many elements it bounded; clip <= 0 is torch's step exactly, and returns 0. */
ptrdiff_t rmsprop(float *restrict param, float *restrict square_avg, const float *restrict grad, ptrdiff_t n,
                  float alpha, float one_minus_alpha, float eps, float neg_lr, float clip) {
    if (clip <= 0) {
        for (ptrdiff_t i = 0; i < n; i++) {
            float g = grad[i];
            float s = square_avg[i] * alpha + one_minus_alpha * g * g;
            square_avg[i] = s;
            param[i] = param[i] + neg_lr * g / (sqrtf(s) + eps);
        }
        return 0;
    }
    ptrdiff_t clipped = 0;
    for (ptrdiff_t i = 0; i < n; i++) {
        float g = grad[i];
        float s = square_avg[i] * alpha + one_minus_alpha * g * g;
        square_avg[i] = s;
        float u = g / (sqrtf(s) + eps);
        clipped += (u > clip) | (u < -clip);
        u = fminf(fmaxf(u, -clip), clip);
        param[i] = param[i] + neg_lr * u;
    }
    return clipped;
}

/* The unbounded step above, with each new weight also written to out: the parameters a worker is sent next,
 * stored in the same pass instead of read back for a copy afterwards (bit for bit that copy). */
void rmsprop_into(float *restrict param, float *restrict square_avg, const float *restrict grad,
                  float *restrict out, ptrdiff_t n, float alpha, float one_minus_alpha, float eps, float neg_lr) {
    for (ptrdiff_t i = 0; i < n; i++) {
        float g = grad[i];
        float s = square_avg[i] * alpha + one_minus_alpha * g * g;
        square_avg[i] = s;
        float w = param[i] + neg_lr * g / (sqrtf(s) + eps);
        param[i] = w;
        out[i] = w;
    }
}
