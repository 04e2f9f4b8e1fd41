/*
 * The two SDL_gfx calls CarRacing draws its road and grass with, pygame.gfxdraw.aapolygon followed by
 * pygame.gfxdraw.filled_polygon, re-implemented for one batch of polygons per frame.
 *
 * It must write the same pixels as the SDL_gfx that pygame-ce ships, so it follows that library's arithmetic
 * rather than a cleaner rasterizer: 16.16 fixed-point scanline crossings with its rounding, Wu lines whose
 * error accumulator is a wrapping 32-bit counter, its single-precision Cohen-Sutherland clipping (which can
 * swap the endpoints, and the unweighted first pixel goes wherever the swap put it), and its per-channel
 * blend done in unsigned 32-bit arithmetic that wraps. tests/test_car_racing.py compares every frame with
 * stock CarRacing; envs/gfx.py compiles this file and falls back to pygame when it cannot.
 *
 * Only 32-bit surfaces without per-pixel alpha, opaque colours, and coordinates small enough that no integer
 * intermediate overflows (envs/gfx.py checks): what CarRacing draws.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#if defined(__SSE2__) && !defined(GFX_NO_SIMD)
#include <emmintrin.h>
#define GFX_SIMD 1
#else
#define GFX_SIMD 0
#endif

/* n pixels of one colour from p: the fills write most of the canvas's 3 MB, and a store a pixel is what the
 * compiler makes of the plain loop (it cannot rule out that the pixels alias the span table). */
static void fill_pixels(uint32_t *p, int n, uint32_t color) {
    int i = 0;
#if GFX_SIMD
    __m128i v = _mm_set1_epi32((int)color);
    for (; i + 4 <= n; i += 4) _mm_storeu_si128((__m128i *)(p + i), v);
#endif
    for (; i < n; i++) p[i] = color;
}

typedef struct {
    uint32_t *pixels;
    int pitch; /* in pixels */
    int width, height;
    int top; /* rows above it are clipped as part of the canvas but never written: nobody reads them */
    uint32_t mask[3];
    uint32_t shift[3];
} canvas;

enum { LEFT = 1, RIGHT = 2, BOTTOM = 4, TOP = 8 };

static int inside(const canvas *c, int x, int y) { return x >= 0 && x < c->width && y >= c->top && y < c->height; }

static void plot(const canvas *c, int x, int y, uint32_t color) {
    if (inside(c, x, y)) c->pixels[y * c->pitch + x] = color;
}

/* An anti-aliasing pixel: SDL_gfx scales the colour's alpha (255) by weight/256 and then blends each channel
 * as dst + ((src - dst) * alpha >> 8), with the subtraction wrapping in uint32. */
static void plot_weighted(const canvas *c, int16_t x, int16_t y, uint32_t color, uint32_t weight) {
    uint32_t alpha = (255u * weight) >> 8;
    if (!inside(c, x, y)) return;
    uint32_t *p = c->pixels + y * c->pitch + x, old = *p, out = 0;
    for (int i = 0; i < 3; i++) {
        uint32_t m = c->mask[i], s = c->shift[i];
        out |= ((old & m) + (((((color & m) - (old & m)) >> s) * alpha >> 8) << s)) & m;
    }
    *p = out;
}

static void hline(const canvas *c, int16_t x1, int16_t x2, int16_t y, uint32_t color) {
    if (x1 > x2) { int16_t t = x1; x1 = x2; x2 = t; }
    if (x2 < 0 || x1 > c->width - 1 || y < c->top || y > c->height - 1) return;
    if (x1 < 0) x1 = 0;
    if (x2 > c->width - 1) x2 = (int16_t)(c->width - 1);
    fill_pixels(c->pixels + y * c->pitch + x1, x2 - x1 + 1, color);
}

static void vline(const canvas *c, int16_t x, int16_t y1, int16_t y2, uint32_t color) {
    if (y1 > y2) { int16_t t = y1; y1 = y2; y2 = t; }
    if (x < 0 || x > c->width - 1 || y2 < c->top || y1 > c->height - 1) return;
    if (y1 < c->top) y1 = (int16_t)c->top;
    if (y2 > c->height - 1) y2 = (int16_t)(c->height - 1);
    for (int y = y1; y <= y2; y++) c->pixels[y * c->pitch + x] = color;
}

static int outcode(const canvas *c, int16_t x, int16_t y) {
    int code = 0;
    if (x < 0) code |= LEFT;
    else if (x > c->width - 1) code |= RIGHT;
    if (y < 0) code |= TOP;
    else if (y > c->height - 1) code |= BOTTOM;
    return code;
}

/* Cohen-Sutherland as SDL_gfx does it: slope in float, each move truncated to int16. 0 when nothing is left. */
static int clip_line(const canvas *c, int16_t *x1, int16_t *y1, int16_t *x2, int16_t *y2) {
    const int16_t left = 0, right = (int16_t)(c->width - 1), top = 0, bottom = (int16_t)(c->height - 1);
    for (;;) {
        int code1 = outcode(c, *x1, *y1), code2 = outcode(c, *x2, *y2);
        if (!(code1 | code2)) return 1;
        if (code1 & code2) return 0;
        if (!code1) {
            int16_t t = *x1; *x1 = *x2; *x2 = t;
            t = *y1; *y1 = *y2; *y2 = t;
            int tc = code1; code1 = code2; code2 = tc;
        }
        float m = (*x2 != *x1) ? (float)(*y2 - *y1) / (float)(*x2 - *x1) : 1.0f;
        if (code1 & LEFT) {
            *y1 += (int16_t)((left - *x1) * m);
            *x1 = left;
        } else if (code1 & RIGHT) {
            *y1 += (int16_t)((right - *x1) * m);
            *x1 = right;
        } else if (code1 & BOTTOM) {
            if (*x2 != *x1) *x1 += (int16_t)((bottom - *y1) / m);
            *y1 = bottom;
        } else if (code1 & TOP) {
            if (*x2 != *x1) *x1 += (int16_t)((top - *y1) / m);
            *y1 = top;
        }
    }
}

/* One edge of an outline, without its end point. */
static void aa_line(const canvas *c, int16_t x1, int16_t y1, int16_t x2, int16_t y2, uint32_t color) {
    if (!clip_line(c, &x1, &y1, &x2, &y2)) return;
    int32_t xx0 = x1, yy0 = y1, xx1 = x2, yy1 = y2;
    if (yy0 > yy1) {
        int32_t t = yy0; yy0 = yy1; yy1 = t;
        t = xx0; xx0 = xx1; xx1 = t;
    }
    int dx = xx1 - xx0, dy = yy1 - yy0;
    if (dx == 0) {
        if (dy > 0) vline(c, x1, (int16_t)yy0, (int16_t)(yy0 + dy), color);
        else plot(c, x1, y1, color);
        return;
    }
    if (dy == 0) {
        hline(c, (int16_t)xx0, (int16_t)(xx0 + dx), y1, color);
        return;
    }
    int xdir = 1;
    if (dx < 0) { xdir = -1; dx = -dx; }
    uint32_t erracc = 0, before, weight;
    plot(c, x1, y1, color); /* the clipped first point, which after a swap is not where the walk starts */
    if (dy > dx) {
        uint32_t erradj = (uint32_t)((dx << 16) / dy) << 16;
        int32_t next_x = xx0 + xdir;
        while (--dy) {
            before = erracc;
            erracc += erradj;
            if (erracc <= before) { xx0 = next_x; next_x += xdir; }
            yy0++;
            weight = (erracc >> 24) & 255;
            plot_weighted(c, (int16_t)xx0, (int16_t)yy0, color, 255 - weight);
            plot_weighted(c, (int16_t)next_x, (int16_t)yy0, color, weight);
        }
    } else {
        /* dx == dy makes erradj 2^32, which wraps to 0: every step then counts as a rollover */
        uint32_t erradj = (uint32_t)((dy << 16) / dx) << 16;
        int32_t next_y = yy0 + 1;
        while (--dx) {
            before = erracc;
            erracc += erradj;
            if (erracc <= before) { yy0 = next_y; next_y++; }
            xx0 += xdir;
            weight = (erracc >> 24) & 255;
            plot_weighted(c, (int16_t)xx0, (int16_t)yy0, color, 255 - weight);
            plot_weighted(c, (int16_t)xx0, (int16_t)next_y, color, weight);
        }
    }
}

static void aa_polygon(const canvas *c, const int16_t *vx, const int16_t *vy, int n, uint32_t color) {
    for (int i = 1; i < n; i++) aa_line(c, vx[i - 1], vy[i - 1], vx[i], vy[i], color);
    aa_line(c, vx[n - 1], vy[n - 1], vx[0], vy[0], color);
}

/* The spans SDL_gfx's filledPolygon fills on row y, clipped to the canvas; returns how many (pairs in span). */
static int row_spans(const canvas *c, const int16_t *vx, const int16_t *vy, int n, int maxy, int y, int *span) {
    int crossings[16], count = 0, spans = 0;
    for (int i = 0; i < n; i++) {
        int a = i ? i - 1 : n - 1, b = i;
        int x1, y1, x2, y2;
        if (vy[a] < vy[b]) { x1 = vx[a]; y1 = vy[a]; x2 = vx[b]; y2 = vy[b]; }
        else if (vy[a] > vy[b]) { x1 = vx[b]; y1 = vy[b]; x2 = vx[a]; y2 = vy[a]; }
        else continue;
        if ((y >= y1 && y < y2) || (y == maxy && y > y1 && y <= y2))
            crossings[count++] = ((65536 * (y - y1)) / (y2 - y1)) * (x2 - x1) + 65536 * x1;
    }
    for (int i = 1; i < count; i++) { /* insertion sort: at most n crossings */
        int v = crossings[i], j = i - 1;
        while (j >= 0 && crossings[j] > v) { crossings[j + 1] = crossings[j]; j--; }
        crossings[j + 1] = v;
    }
    for (int i = 0; i + 1 < count; i += 2) {
        int xa = crossings[i] + 1, xb = crossings[i + 1] - 1;
        int16_t left = (int16_t)((xa >> 16) + ((xa & 32768) >> 15)), right = (int16_t)((xb >> 16) + ((xb & 32768) >> 15));
        if (left > right) { int16_t t = left; left = right; right = t; } /* hline draws a reversed span too */
        if (right < 0 || left > c->width - 1) continue;
        span[2 * spans] = left < 0 ? 0 : left;
        span[2 * spans + 1] = right > c->width - 1 ? c->width - 1 : right;
        spans++;
    }
    return spans;
}

static void row_range(const canvas *c, const int16_t *vy, int n, int *first, int *last, int *maxy) {
    int lo = vy[0], hi = vy[0];
    for (int i = 1; i < n; i++) {
        if (vy[i] < lo) lo = vy[i];
        else if (vy[i] > hi) hi = vy[i];
    }
    /* rows outside the canvas draw nothing; maxy keeps its meaning for SDL_gfx's last-row rule */
    *first = lo < c->top ? c->top : lo;
    *last = hi > c->height - 1 ? c->height - 1 : hi;
    *maxy = hi;
}

/* Every polygon's fill spans, row by row, found once per frame: the background fill and the polygon fills
 * both read them. Polygon p covers rows first[p] .. first[p] + rows[p] - 1; its row r is entry at[p] + r, with
 * count[entry] spans at span + 2 * MAX_SPANS * entry. n_vertices <= 8 gives at most 4 spans a row. */
enum { MAX_SPANS = 4 };
typedef struct {
    int *first, *rows, *at, *count, *span, total;
} span_table;

static void free_spans(span_table *t) {
    free(t->first);
    free(t->count);
    free(t->span);
}

static int find_spans(const canvas *c, const int16_t *vx, const int16_t *vy, int n_polygons, int n, span_table *t) {
    t->first = malloc(sizeof(int) * 3 * (size_t)(n_polygons + 1));
    t->count = t->span = NULL;
    if (!t->first) return -1;
    t->rows = t->first + n_polygons + 1;
    t->at = t->rows + n_polygons + 1;
    int total = 0, maxy[1], last, scratch[16];
    for (int p = 0; p < n_polygons; p++) {
        row_range(c, vy + p * n, n, &t->first[p], &last, maxy);
        t->rows[p] = last >= t->first[p] ? last - t->first[p] + 1 : 0;
        t->at[p] = total;
        total += t->rows[p];
    }
    t->total = total;
    t->count = malloc(sizeof(int) * (size_t)(total + 1));
    t->span = malloc(sizeof(int) * 2 * MAX_SPANS * (size_t)(total + 1));
    if (!t->count || !t->span) return -1;
    for (int p = 0; p < n_polygons; p++) {
        const int16_t *px = vx + p * n, *py = vy + p * n;
        row_range(c, py, n, &t->first[p], &last, maxy);
        for (int r = 0; r < t->rows[p]; r++) {
            int e = t->at[p] + r, k = row_spans(c, px, py, n, maxy[0], t->first[p] + r, scratch);
            t->count[e] = k;
            memcpy(t->span + 2 * MAX_SPANS * e, scratch, sizeof(int) * 2 * (size_t)k);
        }
    }
    return 0;
}

static void filled_polygon(const canvas *c, const span_table *t, int p, uint32_t color) {
    for (int r = 0; r < t->rows[p]; r++) {
        int e = t->at[p] + r;
        const int *span = t->span + 2 * MAX_SPANS * e;
        uint32_t *row = c->pixels + (t->first[p] + r) * c->pitch;
        for (int s = 0; s < t->count[e]; s++) fill_pixels(row + span[2 * s], span[2 * s + 1] - span[2 * s] + 1, color);
    }
}

/* surface.fill(background) before the batch, skipping every pixel a fill of the batch will overwrite: nothing
 * reads such a pixel in between except an anti-aliased edge whose result that fill overwrites too. The road
 * and grass cover most of the window, so this writes a fraction of its 3 MB. */
static int fill_background(const canvas *c, const span_table *t, int n_polygons, uint32_t bg) {
    int *end = calloc((size_t)c->height + 1, sizeof(int)), *fill = calloc((size_t)c->height + 1, sizeof(int));
    int *spans = malloc(sizeof(int) * 2 * MAX_SPANS * (size_t)(t->total + 1));
    if (!end || !fill || !spans) { free(end); free(fill); free(spans); return -1; }
    for (int p = 0; p < n_polygons; p++)
        for (int r = 0; r < t->rows[p]; r++) end[t->first[p] + r] += t->count[t->at[p] + r];
    for (int y = 1; y <= c->height; y++) end[y] += end[y - 1]; /* end[y]: where row y's spans end */
    for (int p = 0; p < n_polygons; p++) {
        for (int r = 0; r < t->rows[p]; r++) {
            int y = t->first[p] + r, e = t->at[p] + r, base = (y ? end[y - 1] : 0) + fill[y];
            memcpy(spans + 2 * base, t->span + 2 * MAX_SPANS * e, sizeof(int) * 2 * (size_t)t->count[e]);
            fill[y] += t->count[e];
        }
    }
    for (int y = c->top; y < c->height; y++) {
        int *row = spans + 2 * (y ? end[y - 1] : 0), k = fill[y];
        for (int i = 1; i < k; i++) { /* by left end */
            int l = row[2 * i], r = row[2 * i + 1], j = i - 1;
            while (j >= 0 && row[2 * j] > l) { row[2 * j + 2] = row[2 * j]; row[2 * j + 3] = row[2 * j + 1]; j--; }
            row[2 * j + 2] = l; row[2 * j + 3] = r;
        }
        uint32_t *pix = c->pixels + y * c->pitch;
        int x = 0; /* first pixel not yet settled */
        for (int i = 0; i < k; i++) {
            if (row[2 * i] > x) fill_pixels(pix + x, row[2 * i] - x, bg);
            if (row[2 * i + 1] + 1 > x) x = row[2 * i + 1] + 1;
        }
        if (c->width > x) fill_pixels(pix + x, c->width - x, bg);
    }
    free(end);
    free(fill);
    free(spans);
    return 0;
}

/* For each polygon in order: its anti-aliased outline, then its fill, as CarRacing's _draw_colored_polygon;
 * first, with has_background, the surface filled with background. vx, vy: n_polygons * n_vertices int16
 * coordinates (pygame's truncation already applied); colors and background: mapped. Rows above `top` are left
 * as they were, and the lines are still clipped to the whole canvas, as SDL_gfx clips them. */
int draw_polygons(uint32_t *pixels, int pitch, int width, int height, int top, const uint32_t *mask,
                  const uint32_t *shift, const int16_t *vx, const int16_t *vy, int n_polygons, int n_vertices,
                  const uint32_t *colors, int has_background, uint32_t background) {
    if (n_vertices < 3 || n_vertices > 8 || top < 0 || top > height) return -1;
    canvas c = {pixels, pitch, width, height, top, {mask[0], mask[1], mask[2]}, {shift[0], shift[1], shift[2]}};
    span_table t;
    int status = find_spans(&c, vx, vy, n_polygons, n_vertices, &t);
    if (status == 0 && has_background) status = fill_background(&c, &t, n_polygons, background);
    if (status == 0)
        for (int p = 0; p < n_polygons; p++) {
            aa_polygon(&c, vx + p * n_vertices, vy + p * n_vertices, n_vertices, colors[p]);
            filled_polygon(&c, &t, p, colors[p]);
        }
    free_spans(&t);
    return status == 0 ? 0 : -2;
}

/* FastCarRacing's _visible, for n_polygons polygons of n_vertices float64 screen coordinates: the indices of
 * those stock would draw (a vertex within pad of the window, its own test) whose bounding box, widened by
 * margin for the anti-aliased edge, reaches the window. Writes them in order to shown; returns how many. */
int cull(const double *x, const double *y, int n_polygons, int n_vertices, double pad, double width, double height,
         double margin, int32_t *shown) {
    int count = 0;
    for (int p = 0; p < n_polygons; p++) {
        const double *px = x + (long)p * n_vertices, *py = y + (long)p * n_vertices;
        int stock_draws = 0;
        double xmin = px[0], xmax = px[0], ymin = py[0], ymax = py[0];
        for (int v = 0; v < n_vertices; v++) {
            if (px[v] >= -pad && px[v] <= width + pad && py[v] >= -pad && py[v] <= height + pad) stock_draws = 1;
            if (px[v] < xmin) xmin = px[v];
            if (px[v] > xmax) xmax = px[v];
            if (py[v] < ymin) ymin = py[v];
            if (py[v] > ymax) ymax = py[v];
        }
        if (stock_draws && xmax >= -margin && xmin <= width + margin && ymax >= -margin && ymin <= height + margin)
            shown[count++] = p;
    }
    return count;
}

/* pygame.transform.flip(src, False, True), into an existing surface of the same size and pitch. */
void copy_flipped(uint8_t *dst, const uint8_t *src, int pitch, int height) {
    for (int row = 0; row < height; row++) memcpy(dst + (long)row * pitch, src + (long)(height - 1 - row) * pitch, pitch);
}

/* Whether every pixel of one row is `value`. */
int row_is(const uint8_t *pixels, int pitch, int row, int width, uint32_t value) {
    const uint32_t *p = (const uint32_t *)(pixels + (long)row * pitch);
    for (int x = 0; x < width; x++)
        if (p[x] != value) return 0;
    return 1;
}

/*
 * pygame.transform.smoothscale, shrinking in both axes, of the frame CarRacing returns: flip(canvas) with the
 * dashboard drawn over its bottom rows. Row y of that frame is band's row y from band_top down and canvas's
 * row height-1-y above, so the 3 MB flip is never written.
 *
 * The arithmetic is that of pygame-ce's SSE2 filters (its default on x86 and, through sse2neon, on ARM): an X
 * pass over each row into a (dst_w x height) image, then a Y pass over that, in 16-bit lanes, one per
 * channel; here each row of the X pass goes to the Y pass as soon as it is done, which gives the same bytes. Both count in units of 0x4000 per source pixel; a boundary pixel is split as (4 * value * counter)
 * >> 16, and a finished sum is scaled by the reciprocal the same way, then saturated to a byte as
 * _mm_packus_epi16 does. Every row of the X pass runs the same schedule, so the boundaries are found once.
 * With SSE2 the lanes run in its registers, two rows at a time as pygame does; without it (or with
 * GFX_NO_SIMD, which the tests build) one lane at a time, with the same results.
 *
 * Writes (dst_h, dst_w, 3) bytes of the channels at byte offsets rgb[0..2] of each pixel, what surfarray's
 * pixels3d reads. Returns 0, -1 where the sizes do not shrink both ways, -2 when out of memory.
 */

typedef struct {
    int dst_w;
    const int *edge;                 /* the source pixel each destination pixel ends on */
    const uint32_t *take, *keep;     /* how that pixel's weight splits between it and the next */
    uint32_t recip;
} schedule;

static uint32_t pack_lane(uint32_t v) { return (v & 0x8000u) ? 0u : (v > 255u ? 255u : v); }

#if GFX_SIMD
static __m128i two_pixels(const uint32_t *a, const uint32_t *b, int k) {
    __m128i both = _mm_unpacklo_epi32(_mm_cvtsi32_si128((int)a[k]), _mm_cvtsi32_si128((int)b[k]));
    return _mm_unpacklo_epi8(both, _mm_setzero_si128());
}

static void shrink_x_rows(const schedule *s, const uint32_t *a, const uint32_t *b, uint32_t *da, uint32_t *db) {
    __m128i zero = _mm_setzero_si128(), acc = zero, recip = _mm_set1_epi16((short)s->recip);
    int k = 0;
    for (int j = 0; j < s->dst_w; j++) {
        /* four pixels of each row a load; the 16-bit sums wrap, so their order is free */
        for (; k + 4 <= s->edge[j]; k += 4) {
            __m128i va = _mm_loadu_si128((const __m128i *)(a + k)), vb = _mm_loadu_si128((const __m128i *)(b + k));
            __m128i lo = _mm_unpacklo_epi32(va, vb), hi = _mm_unpackhi_epi32(va, vb);
            acc = _mm_add_epi16(acc, _mm_add_epi16(_mm_unpacklo_epi8(lo, zero), _mm_unpackhi_epi8(lo, zero)));
            acc = _mm_add_epi16(acc, _mm_add_epi16(_mm_unpacklo_epi8(hi, zero), _mm_unpackhi_epi8(hi, zero)));
        }
        for (; k < s->edge[j]; k++) acc = _mm_add_epi16(acc, two_pixels(a, b, k));
        __m128i v = _mm_slli_epi16(two_pixels(a, b, k++), 2);
        __m128i d = _mm_add_epi16(_mm_mulhi_epu16(v, _mm_set1_epi16((short)s->take[j])), acc);
        acc = _mm_mulhi_epu16(v, _mm_set1_epi16((short)s->keep[j]));
        d = _mm_packus_epi16(_mm_mulhi_epu16(d, recip), zero);
        da[j] = (uint32_t)_mm_cvtsi128_si32(d);
        db[j] = (uint32_t)_mm_cvtsi128_si32(_mm_srli_si128(d, 4));
    }
}

#if (defined(__x86_64__) || defined(__i386__)) && (defined(__GNUC__) || defined(__clang__)) && !defined(GFX_NO_AVX2)
/* shrink_x_rows for four rows at once where the CPU has AVX2, chosen at run time: rows a and b fill each
 * 256-bit register's low 128 bits exactly as the SSE2 pass fills its register, rows c and d the high 128 bits,
 * and every operation here works within 128-bit halves, so each pair gets the SSE2 pass's arithmetic. */
#include <immintrin.h>
#define GFX_AVX2 1

__attribute__((target("avx2"))) static __m256i four_pixels(const uint32_t *a, const uint32_t *b, const uint32_t *c,
                                                           const uint32_t *d, int k) {
    __m128i ab = _mm_unpacklo_epi32(_mm_cvtsi32_si128((int)a[k]), _mm_cvtsi32_si128((int)b[k]));
    __m128i cd = _mm_unpacklo_epi32(_mm_cvtsi32_si128((int)c[k]), _mm_cvtsi32_si128((int)d[k]));
    return _mm256_unpacklo_epi8(_mm256_set_m128i(cd, ab), _mm256_setzero_si256());
}

__attribute__((target("avx2"))) static void shrink_x_rows4(const schedule *s, const uint32_t *const *src,
                                                           uint32_t *const *dst) {
    const uint32_t *a = src[0], *b = src[1], *c = src[2], *d = src[3];
    __m256i zero = _mm256_setzero_si256(), acc = zero, recip = _mm256_set1_epi16((short)s->recip);
    int k = 0;
    for (int j = 0; j < s->dst_w; j++) {
        for (; k + 4 <= s->edge[j]; k += 4) {
            __m128i va = _mm_loadu_si128((const __m128i *)(a + k)), vb = _mm_loadu_si128((const __m128i *)(b + k));
            __m128i vc = _mm_loadu_si128((const __m128i *)(c + k)), vd = _mm_loadu_si128((const __m128i *)(d + k));
            __m256i lo = _mm256_set_m128i(_mm_unpacklo_epi32(vc, vd), _mm_unpacklo_epi32(va, vb));
            __m256i hi = _mm256_set_m128i(_mm_unpackhi_epi32(vc, vd), _mm_unpackhi_epi32(va, vb));
            acc = _mm256_add_epi16(acc, _mm256_add_epi16(_mm256_unpacklo_epi8(lo, zero), _mm256_unpackhi_epi8(lo, zero)));
            acc = _mm256_add_epi16(acc, _mm256_add_epi16(_mm256_unpacklo_epi8(hi, zero), _mm256_unpackhi_epi8(hi, zero)));
        }
        for (; k < s->edge[j]; k++) acc = _mm256_add_epi16(acc, four_pixels(a, b, c, d, k));
        __m256i v = _mm256_slli_epi16(four_pixels(a, b, c, d, k++), 2);
        __m256i out = _mm256_add_epi16(_mm256_mulhi_epu16(v, _mm256_set1_epi16((short)s->take[j])), acc);
        acc = _mm256_mulhi_epu16(v, _mm256_set1_epi16((short)s->keep[j]));
        out = _mm256_packus_epi16(_mm256_mulhi_epu16(out, recip), zero);
        dst[0][j] = (uint32_t)_mm256_extract_epi32(out, 0);
        dst[1][j] = (uint32_t)_mm256_extract_epi32(out, 1);
        dst[2][j] = (uint32_t)_mm256_extract_epi32(out, 4);
        dst[3][j] = (uint32_t)_mm256_extract_epi32(out, 5);
    }
}

static int have_avx2(void) {
    static int known = -1;
    if (known < 0) {
        __builtin_cpu_init();
        known = __builtin_cpu_supports("avx2") ? 1 : 0;
    }
    return known;
}
#else
#define GFX_AVX2 0
#endif
#else
static void shrink_x_row(const schedule *s, const uint32_t *src, uint32_t *dst) {
    uint32_t even = 0, odd = 0; /* the lanes of bytes 0 and 2, and of 1 and 3, 16 bits each */
    int k = 0;
    for (int j = 0; j < s->dst_w; j++) {
        for (; k < s->edge[j]; k++) {
            even += src[k] & 0x00FF00FFu;
            odd += (src[k] >> 8) & 0x00FF00FFu;
        }
        uint32_t p = src[k++], sums[4] = {even & 0xFFFFu, odd & 0xFFFFu, even >> 16, odd >> 16}, pixel = 0;
        even = odd = 0;
        for (int c = 0; c < 4; c++) {
            uint32_t v = ((p >> (8 * c)) & 0xFFu) << 2;
            uint32_t d = (((v * s->take[j]) >> 16) + sums[c]) & 0xFFFFu;
            uint32_t carry = (v * s->keep[j]) >> 16;
            pixel |= pack_lane((d * s->recip) >> 16) << (8 * c);
            if (c & 1) odd |= carry << (8 * (c - 1));
            else even |= carry << (8 * c);
        }
        dst[j] = pixel;
    }
}
#endif

/* One source row of the Y pass: add it to the accumulators, or finish a destination row into `line`. */
static void shrink_y_row(const uint8_t *src, uint16_t *acc, uint8_t *line, int lanes, int counter, int finish,
                         uint32_t recip) {
    int i = 0;
    uint32_t frac = (uint32_t)(0x4000 - counter);
#if GFX_SIMD
    __m128i zero = _mm_setzero_si128(), r = _mm_set1_epi16((short)recip);
    __m128i c = _mm_set1_epi16((short)counter), f = _mm_set1_epi16((short)frac);
    for (; i + 8 <= lanes; i += 8) {
        __m128i v = _mm_unpacklo_epi8(_mm_loadl_epi64((const __m128i *)(src + i)), zero);
        __m128i a = _mm_loadu_si128((const __m128i *)(acc + i));
        if (!finish) {
            _mm_storeu_si128((__m128i *)(acc + i), _mm_add_epi16(a, v));
            continue;
        }
        v = _mm_slli_epi16(v, 2);
        _mm_storeu_si128((__m128i *)(acc + i), _mm_mulhi_epu16(v, f));
        __m128i d = _mm_mulhi_epu16(_mm_add_epi16(_mm_mulhi_epu16(v, c), a), r);
        _mm_storel_epi64((__m128i *)(line + i), _mm_packus_epi16(d, zero));
    }
#endif
    for (; i < lanes; i++) {
        if (!finish) {
            acc[i] = (uint16_t)(acc[i] + src[i]);
            continue;
        }
        uint32_t v = (uint32_t)src[i] << 2;
        uint32_t d = (((v * (uint32_t)counter) >> 16) + acc[i]) & 0xFFFFu;
        acc[i] = (uint16_t)((v * frac) >> 16);
        line[i] = (uint8_t)pack_lane((d * recip) >> 16);
    }
}

int smooth_flipped(const uint8_t *canvas, const uint8_t *band, int pitch, int width, int height, int band_top,
                   uint8_t *out, int dst_w, int dst_h, const int32_t *rgb) {
    if (dst_w < 1 || dst_h < 1 || dst_w >= width || dst_h >= height) return -1;
    int xspace = 0x4000 * width / dst_w, yspace = 0x4000 * height / dst_h;
    int *edge = malloc(sizeof(int) * (size_t)dst_w);
    uint32_t *take = malloc(sizeof(uint32_t) * 2 * (size_t)dst_w);
    uint8_t *temp = malloc((size_t)dst_w * 4 * 4);
    uint16_t *acc = calloc((size_t)dst_w * 4, sizeof(uint16_t));
    uint8_t *line = malloc((size_t)dst_w * 4);
    int status = 0;
    if (!edge || !take || !temp || !acc || !line) { status = -2; goto done; }
    schedule s = {dst_w, edge, take, take + dst_w, (uint16_t)(0x40000000 / xspace)};
    int written = 0, counter = xspace;
    for (int x = 0; x < width && written < dst_w; x++) {
        if (counter > 0x4000) { counter -= 0x4000; continue; }
        edge[written] = x;
        take[written] = (uint32_t)counter;
        take[dst_w + written] = (uint32_t)(0x4000 - counter);
        written++;
        counter = xspace - (0x4000 - counter);
    }
    if (written != dst_w) { status = -1; goto done; }
#define FRAME_ROW(y) ((const uint32_t *)((y) >= band_top ? band + (long)(y) * pitch : canvas + (long)(height - 1 - (y)) * pitch))
#define TEMP_ROW(i) ((uint32_t *)(temp + (long)(i) * dst_w * 4))
    /* Each source row's X pass is handed to the Y pass at once, so what it writes is still in L1 */
    int row = 0;
    uint32_t yrecip = (uint16_t)(0x40000000 / yspace);
    counter = yspace;
    for (int y = 0; y < height && row < dst_h;) {
#if GFX_SIMD
        int rows;
#if GFX_AVX2
        if (y + 4 <= height && have_avx2()) {
            const uint32_t *src[4] = {FRAME_ROW(y), FRAME_ROW(y + 1), FRAME_ROW(y + 2), FRAME_ROW(y + 3)};
            uint32_t *dst[4] = {TEMP_ROW(0), TEMP_ROW(1), TEMP_ROW(2), TEMP_ROW(3)};
            shrink_x_rows4(&s, src, dst);
            rows = 4;
        } else
#endif
        {
            int y2 = y + 1 < height ? y + 1 : y;
            rows = y2 - y + 1;
            shrink_x_rows(&s, FRAME_ROW(y), FRAME_ROW(y2), TEMP_ROW(0), TEMP_ROW(1));
        }
#else
        int rows = 1;
        shrink_x_row(&s, FRAME_ROW(y), TEMP_ROW(0));
#endif
        for (int i = 0; i < rows && row < dst_h; i++) {
            int finish = counter <= 0x4000;
            shrink_y_row((const uint8_t *)TEMP_ROW(i), acc, line, dst_w * 4, counter, finish, yrecip);
            if (!finish) {
                counter -= 0x4000;
                continue;
            }
            uint8_t *o = out + (long)row * dst_w * 3;
            for (int j = 0; j < dst_w; j++)
                for (int c = 0; c < 3; c++) o[3 * j + c] = line[4 * j + rgb[c]];
            row++;
            counter = yspace - (0x4000 - counter);
        }
        y += rows;
    }
    if (row != dst_h) status = -1;
done:
    free(edge);
    free(take);
    free(temp);
    free(acc);
    free(line);
    return status;
}
