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
#include <stdint.h>
#ifdef __SSE2__
#include <emmintrin.h>
#endif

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
 * stored in the same pass instead of read back for a copy afterwards (bit for bit that copy). Where SSE2 is
 * there (every x86-64), out is written with streaming stores: nothing in this pass reads it, so its cache
 * lines need not be fetched before they are overwritten, one stream of the six fewer
 * (runs/baseline/rank0-streamed-store). The arithmetic is the scalar loop's, four lanes at a time, in the
 * same order and rounding: _mm_sqrt_ps and _mm_div_ps are correctly rounded, as sqrtf and / are. */
static inline float step_one(float *restrict param, float *restrict square_avg, float g, ptrdiff_t i, float alpha,
                             float one_minus_alpha, float eps, float neg_lr) {
    float s = square_avg[i] * alpha + one_minus_alpha * g * g;
    square_avg[i] = s;
    float w = param[i] + neg_lr * g / (sqrtf(s) + eps);
    param[i] = w;
    return w;
}

void rmsprop_into(float *restrict param, float *restrict square_avg, const float *restrict grad,
                  float *restrict out, ptrdiff_t n, float alpha, float one_minus_alpha, float eps, float neg_lr) {
    ptrdiff_t i = 0;
#ifdef __SSE2__
    for (; i < n && ((uintptr_t)(out + i) & 15); i++)  /* to out's first 16-byte boundary */
        out[i] = step_one(param, square_avg, grad[i], i, alpha, one_minus_alpha, eps, neg_lr);
    const __m128 a = _mm_set1_ps(alpha), oma = _mm_set1_ps(one_minus_alpha), e = _mm_set1_ps(eps),
                 nl = _mm_set1_ps(neg_lr);
    for (; i + 4 <= n; i += 4) {
        __m128 g = _mm_loadu_ps(grad + i);
        __m128 s = _mm_add_ps(_mm_mul_ps(_mm_loadu_ps(square_avg + i), a), _mm_mul_ps(_mm_mul_ps(oma, g), g));
        _mm_storeu_ps(square_avg + i, s);
        __m128 w = _mm_add_ps(_mm_loadu_ps(param + i), _mm_div_ps(_mm_mul_ps(nl, g), _mm_add_ps(_mm_sqrt_ps(s), e)));
        _mm_storeu_ps(param + i, w);
        _mm_stream_ps(out + i, w);
    }
    _mm_sfence();  /* the streamed weights are in memory before the reply that sends them is posted */
#endif
    for (; i < n; i++)
        out[i] = step_one(param, square_avg, grad[i], i, alpha, one_minus_alpha, eps, neg_lr);
}
