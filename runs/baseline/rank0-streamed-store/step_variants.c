/* Two variants of rank 0's step for runs/baseline/rank0-streamed-store/bench.py: a3c/fused.c's rmsprop_into loop
 * ("plain"), and the same arithmetic in SSE with the reply's weights written by streaming stores ("streamed"). */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <immintrin.h>
void plain(float *restrict param, float *restrict sq, const float *restrict grad, float *restrict out, ptrdiff_t n,
           float alpha, float oma, float eps, float neg_lr) {
    for (ptrdiff_t i = 0; i < n; i++) {
        float g = grad[i];
        float s = sq[i] * alpha + oma * g * g;
        sq[i] = s;
        float w = param[i] + neg_lr * g / (sqrtf(s) + eps);
        param[i] = w;
        out[i] = w;
    }
}
void streamed(float *restrict param, float *restrict sq, const float *restrict grad, float *restrict out, ptrdiff_t n,
              float alpha, float oma, float eps, float neg_lr) {
    ptrdiff_t i = 0;
    for (; i < n && ((uintptr_t)(out + i) & 15); i++) {
        float g = grad[i];
        float s = sq[i] * alpha + oma * g * g;
        sq[i] = s;
        float w = param[i] + neg_lr * g / (sqrtf(s) + eps);
        param[i] = w;
        out[i] = w;
    }
    __m128 va = _mm_set1_ps(alpha), vo = _mm_set1_ps(oma), ve = _mm_set1_ps(eps), vl = _mm_set1_ps(neg_lr);
    for (; i + 4 <= n; i += 4) {
        __m128 g = _mm_loadu_ps(grad + i);
        __m128 s = _mm_add_ps(_mm_mul_ps(_mm_loadu_ps(sq + i), va), _mm_mul_ps(_mm_mul_ps(vo, g), g));
        _mm_storeu_ps(sq + i, s);
        __m128 w = _mm_add_ps(_mm_loadu_ps(param + i), _mm_div_ps(_mm_mul_ps(vl, g), _mm_add_ps(_mm_sqrt_ps(s), ve)));
        _mm_storeu_ps(param + i, w);
        _mm_stream_ps(out + i, w);
    }
    for (; i < n; i++) {
        float g = grad[i];
        float s = sq[i] * alpha + oma * g * g;
        sq[i] = s;
        float w = param[i] + neg_lr * g / (sqrtf(s) + eps);
        param[i] = w;
        out[i] = w;
    }
    _mm_sfence();
}
