/* covio's photometric loss kernel: SSIM (3x3 box window, reflection padding) + L1 of warped
 * source images against their target, the per-pixel minimum over the sources and the
 * auto-mask's identity losses, forward and backward, in one pass over the pixels.
 *
 * Plain C99, float32, single-threaded (the caller runs independent planes on several threads:
 * ctypes releases the interpreter lock). Compiled at first use by covio.native; the Python
 * side checks shapes, dtypes and contiguity before calling. The formulas are those of
 * covio.losses (_ssim_terms, _ssim_l1_backward_from_statistics), written per pixel:
 *
 *   mu_x, xx, xy = box means of x, x*x, x*y;  mu_y, yy = box means of y, y*y (given)
 *   a = 2 mu_x mu_y + C1          b = 2 (xy - mu_x mu_y) + C2
 *   c = mu_x^2 + mu_y^2 + C1      d = (xx - mu_x^2) + (yy - mu_y^2) + C2
 *   loss = alpha mean_c clamp((1 - ab/(cd)) / 2, 0, 1) + (1 - alpha) mean_c |y - x|
 *
 * The box mean's reflection padding maps row -1 to 1 and row H to H - 2 (columns alike), so
 * its adjoint along one axis of length n >= 4 is
 *   adj[0] = g0 + g1,  adj[1] = 2 g0 + g1 + g2,  adj[k] = g(k-1) + g(k) + g(k+1),
 *   adj[n-2] = g(n-3) + g(n-2) + 2 g(n-1),  adj[n-1] = g(n-2) + g(n-1).
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define SSIM_C1 (0.01f * 0.01f)
#define SSIM_C2 (0.03f * 0.03f)

static inline int reflect(int i, int n) { return i < 0 ? 1 : (i >= n ? n - 2 : i); }

/* SSIM's factors at one pixel from the box means: SSIM = (a b) / (c d). */
static inline void ssim_factors(float m, float n, float mxx, float mxy, float myy, float *a,
                                float *b, float *c, float *d) {
    *a = 2.0f * m * n + SSIM_C1;
    *b = 2.0f * (mxy - m * n) + SSIM_C2;
    *c = m * m + n * n + SSIM_C1;
    *d = (mxx - m * m) + (myy - n * n) + SSIM_C2;
}

/* Vertical 3-sums of x, x*x and x*y for output row i (rows i-1, i, i+1, reflected). */
static void vertical_sums(const float *restrict x, const float *restrict y, int H, int W, int i,
                          float *restrict vx, float *restrict vxx, float *restrict vxy) {
    const float *restrict x0 = x + (size_t)reflect(i - 1, H) * W, *x1 = x + (size_t)i * W,
                *x2 = x + (size_t)reflect(i + 1, H) * W;
    const float *restrict y0 = y + (size_t)reflect(i - 1, H) * W, *y1 = y + (size_t)i * W,
                *y2 = y + (size_t)reflect(i + 1, H) * W;
    for (int j = 0; j < W; ++j) {
        vx[j] = (x0[j] + x1[j]) + x2[j];
        vxx[j] = (x0[j] * x0[j] + x1[j] * x1[j]) + x2[j] * x2[j];
        vxy[j] = (x0[j] * y0[j] + x1[j] * y1[j]) + x2[j] * y2[j];
    }
}

/* Horizontal 3-sum (reflected) of v, times 1/9: the box mean's row. */
static void horizontal_mean(const float *restrict v, int W, float *restrict out) {
    const float ninth = 1.0f / 9.0f;
    out[0] = ((v[1] + v[0]) + v[1]) * ninth;
    for (int j = 1; j < W - 1; ++j) out[j] = ((v[j - 1] + v[j]) + v[j + 1]) * ninth;
    out[W - 1] = ((v[W - 2] + v[W - 1]) + v[W - 2]) * ninth;
}

/* Row i of the 3x3 box means of x, x*x and x*y (reflection padding) into mx, mxx, mxy; vx, vxx,
 * vxy are scratch rows (left holding the vertical sums). */
static void box_means_row(const float *x, const float *y, int H, int W, int i, float *vx,
                          float *vxx, float *vxy, float *mx, float *mxx, float *mxy) {
    vertical_sums(x, y, H, W, i, vx, vxx, vxy);
    horizontal_mean(vx, W, mx);
    horizontal_mean(vxx, W, mxx);
    horizontal_mean(vxy, W, mxy);
}

/* The adjoint of the reflected 3-sum along a row of length W >= 4. */
static void horizontal_adjoint(const float *restrict g, int W, float *restrict out) {
    out[0] = g[0] + g[1];
    out[1] = 2.0f * g[0] + g[1] + g[2];
    for (int j = 2; j < W - 2; ++j) out[j] = g[j - 1] + g[j] + g[j + 1];
    out[W - 2] = g[W - 3] + g[W - 2] + 2.0f * g[W - 1];
    out[W - 1] = g[W - 2] + g[W - 1];
}

/* Rows (i-1, i, i+1) of a plane as three pointers and their weights for the vertical adjoint
 * at row i (see the header). */
static void vertical_adjoint_rows(const float *plane, int H, int W, int i, const float **r,
                                  float *w) {
    if (i == 0) {
        r[0] = plane; r[1] = plane + W; r[2] = plane + W; w[0] = 1; w[1] = 1; w[2] = 0;
    } else if (i == 1) {
        r[0] = plane; r[1] = plane + W; r[2] = plane + 2 * (size_t)W; w[0] = 2; w[1] = 1; w[2] = 1;
    } else if (i == H - 2) {
        r[0] = plane + (size_t)(i - 1) * W; r[1] = plane + (size_t)i * W;
        r[2] = plane + (size_t)(i + 1) * W; w[0] = 1; w[1] = 1; w[2] = 2;
    } else if (i == H - 1) {
        r[0] = plane + (size_t)(i - 1) * W; r[1] = plane + (size_t)i * W;
        r[2] = plane + (size_t)i * W; w[0] = 1; w[1] = 1; w[2] = 0;
    } else {
        r[0] = plane + (size_t)(i - 1) * W; r[1] = plane + (size_t)i * W;
        r[2] = plane + (size_t)(i + 1) * W; w[0] = 1; w[1] = 1; w[2] = 1;
    }
}

/* One row of the gradient at x: the column adjoints (rows m*, q*, p* weighted w*) of the box
 * means' gradients, chained through mu_x = box(x), xx = box(x*x), xy = box(x*y), plus L1. */
static void chain_row(const float *restrict m0, const float *restrict m1, const float *restrict m2,
                      const float *restrict q0, const float *restrict q1, const float *restrict q2,
                      const float *restrict p0, const float *restrict p1, const float *restrict p2,
                      float w0, float w1, float w2, const float *restrict x,
                      const float *restrict y, const float *restrict gs, float alpha, int W,
                      float *restrict out) {
    for (int j = 0; j < W; ++j) {
        float a_mu = w0 * m0[j] + w1 * m1[j] + w2 * m2[j];
        float a_xx = w0 * q0[j] + w1 * q1[j] + w2 * q2[j];
        float a_xy = w0 * p0[j] + w1 * p1[j] + w2 * p2[j];
        float diff = x[j] - y[j];
        float sign = diff > 0.0f ? 1.0f : (diff < 0.0f ? -1.0f : 0.0f);
        out[j] = a_mu + 2.0f * x[j] * a_xx + y[j] * a_xy + (1.0f - alpha) * gs[j] * sign;
    }
}

/* Fold candidate row v (index t) into the running minimum (best, index): strictly smaller
 * wins, so ties keep the first; a NaN replaces a number and then stays. */
static void minimum_row(const float *restrict v, uint8_t t, int W, float *restrict best,
                        uint8_t *restrict index) {
    for (int j = 0; j < W; ++j) {
        int take = v[j] < best[j] || (v[j] != v[j] && best[j] == best[j]);
        best[j] = take ? v[j] : best[j];
        index[j] = take ? t : index[j];
    }
}

/* One row of the gradients at the box means mu_x, xx, xy (each times 1/9, the box mean's) from
 * gs, the gradient at the per-channel loss, masked to the pixels this source won. */
static void box_gradients_row(const float *restrict mx, const float *restrict mxx,
                              const float *restrict mxy, const float *restrict my,
                              const float *restrict myy, const float *restrict gs, float alpha,
                              int W, float *restrict g_mu, float *restrict g_xx,
                              float *restrict g_xy) {
    for (int j = 0; j < W; ++j) {
        float m = mx[j], n = my[j], a, b, cc, d;
        ssim_factors(m, n, mxx[j], mxy[j], myy[j], &a, &b, &cc, &d);
        float inv = 1.0f / (cc * d);
        float ssim = (a * b) * inv;
        float dis = (1.0f - ssim) / 2.0f;
        float g_ssim = (dis >= 0.0f && dis <= 1.0f) ? gs[j] * (-0.5f * alpha) : 0.0f;
        float over = g_ssim * inv;
        float gss = g_ssim * ssim;
        /* at mu_x, xx and xy (1/d - 1/c = (c - d) / (cd)), each times 1/9 (the box mean's) */
        g_mu[j] = (2.0f * n * (b - a) * over + 2.0f * m * gss * ((cc - d) * inv)) * (1.0f / 9.0f);
        g_xx[j] = (-gss * cc * inv) * (1.0f / 9.0f);
        g_xy[j] = (2.0f * a * over) * (1.0f / 9.0f);
    }
}

/* Forward of one target: warped (S, C, H, W), target / mu_y / yy (C, H, W), identity (I, H, W)
 * or NULL when I == 0. Writes out (H, W), the minimum over [identity..., sources...] of the
 * per-pixel losses, and argmin (H, W), its index (the first on ties; NaN propagates).
 * Returns 0, or 1 when out of memory. */
int covio_photometric_forward(const float *warped, const float *target, const float *mu_y,
                              const float *yy, const float *identity, int S, int I, int C, int H,
                              int W, float alpha, float *out, uint8_t *argmin) {
    float *buf = malloc(sizeof(float) * (size_t)W * (6 + S));
    if (!buf) return 1;
    float *vx = buf, *vxx = buf + W, *vxy = buf + 2 * W, *mx = buf + 3 * W, *mxx = buf + 4 * W,
          *mxy = buf + 5 * W, *loss = buf + 6 * W;
    const size_t plane = (size_t)H * W;
    const float inv_c = 1.0f / (float)C;
    for (int i = 0; i < H; ++i) {
        for (int s = 0; s < S; ++s) {
            float *ls = loss + (size_t)s * W;
            memset(ls, 0, sizeof(float) * W);
            for (int c = 0; c < C; ++c) {
                const float *x = warped + ((size_t)s * C + c) * plane;
                const float *y = target + (size_t)c * plane;
                box_means_row(x, y, H, W, i, vx, vxx, vxy, mx, mxx, mxy);
                const float *my = mu_y + (size_t)c * plane + (size_t)i * W;
                const float *myy = yy + (size_t)c * plane + (size_t)i * W;
                const float *xr = x + (size_t)i * W, *yr = y + (size_t)i * W;
                for (int j = 0; j < W; ++j) {
                    float a, b, cc, d;
                    ssim_factors(mx[j], my[j], mxx[j], mxy[j], myy[j], &a, &b, &cc, &d);
                    float v = (1.0f - (a * b) / (cc * d)) / 2.0f;
                    v = v < 0.0f ? 0.0f : (v > 1.0f ? 1.0f : v);
                    ls[j] += alpha * inv_c * v + (1.0f - alpha) * inv_c * fabsf(yr[j] - xr[j]);
                }
            }
        }
        float *o = out + (size_t)i * W;
        uint8_t *k = argmin + (size_t)i * W;
        for (int t = 0; t < I + S; ++t) {
            const float *v = t < I ? identity + (size_t)t * plane + (size_t)i * W
                                   : loss + (size_t)(t - I) * W;
            if (t == 0) {
                memcpy(o, v, sizeof(float) * W);
                memset(k, 0, W);
            } else {
                minimum_row(v, (uint8_t)t, W, o, k);
            }
        }
    }
    free(buf);
    return 0;
}

/* Backward of covio_photometric_forward for one target: grad (H, W) of out, argmin (H, W) from
 * the forward pass; writes grad_warped (S, C, H, W). Needs H, W >= 4. Returns 0, or 1 when
 * out of memory. */
int covio_photometric_backward(const float *grad, const uint8_t *argmin, const float *warped,
                               const float *target, const float *mu_y, const float *yy, int S,
                               int I, int C, int H, int W, float alpha, float *grad_warped) {
    const size_t plane = (size_t)H * W;
    float *planes = malloc(sizeof(float) * (3 * plane + 7 * (size_t)W));
    if (!planes) return 1;
    float *p_mu = planes, *p_xx = planes + plane, *p_xy = planes + 2 * plane;
    float *row = planes + 3 * plane;
    float *vx = row, *vxx = row + W, *vxy = row + 2 * W, *mx = row + 3 * W, *mxx = row + 4 * W,
          *mxy = row + 5 * W, *gs = row + 6 * W;
    const float inv_c = 1.0f / (float)C;
    for (int s = 0; s < S; ++s) {
        const uint8_t mine = (uint8_t)(I + s);
        for (int c = 0; c < C; ++c) {
            const float *x = warped + ((size_t)s * C + c) * plane;
            const float *y = target + (size_t)c * plane;
            /* pass 1: the gradients at the box means, adjoint along the rows, times 1/9 */
            for (int i = 0; i < H; ++i) {
                box_means_row(x, y, H, W, i, vx, vxx, vxy, mx, mxx, mxy);
                const float *my = mu_y + (size_t)c * plane + (size_t)i * W;
                const float *myy = yy + (size_t)c * plane + (size_t)i * W;
                const float *g = grad + (size_t)i * W;
                const uint8_t *k = argmin + (size_t)i * W;
                for (int j = 0; j < W; ++j) gs[j] = g[j] * inv_c * (float)(k[j] == mine);
                box_gradients_row(mx, mxx, mxy, my, myy, gs, alpha, W, vx, vxx, vxy);
                horizontal_adjoint(vx, W, p_mu + (size_t)i * W);
                horizontal_adjoint(vxx, W, p_xx + (size_t)i * W);
                horizontal_adjoint(vxy, W, p_xy + (size_t)i * W);
            }
            /* pass 2: the adjoint along the columns, then the chain rule to x */
            float *gx = grad_warped + ((size_t)s * C + c) * plane;
            for (int i = 0; i < H; ++i) {
                const float *r_mu[3], *r_xx[3], *r_xy[3];
                float w[3];
                vertical_adjoint_rows(p_mu, H, W, i, r_mu, w);
                vertical_adjoint_rows(p_xx, H, W, i, r_xx, w);
                vertical_adjoint_rows(p_xy, H, W, i, r_xy, w);
                const float *xr = x + (size_t)i * W, *yr = y + (size_t)i * W;
                const float *g = grad + (size_t)i * W;
                const uint8_t *k = argmin + (size_t)i * W;
                float *o = gx + (size_t)i * W;
                for (int j = 0; j < W; ++j) gs[j] = g[j] * inv_c * (float)(k[j] == mine);
                chain_row(r_mu[0], r_mu[1], r_mu[2], r_xx[0], r_xx[1], r_xx[2], r_xy[0], r_xy[1],
                          r_xy[2], w[0], w[1], w[2], xr, yr, gs, alpha, W, o);
            }
        }
    }
    free(planes);
    return 0;
}

/* ---- The warp: back-project, transform, project, sample (bilinear, border padding) ----
 *
 * For target pixel p with ray r_p = K^-1 (u, v, 1) and depth z_p, source s with projection
 * P_s = K T_source_target[:3, :] (3x4): cam = P_s[:, :3] (r_p z_p) + P_s[:, 3], the source
 * pixel (u, v) = (cam0, cam1) / (cam2 + 1e-7), clamped to [0, W-1] x [0, H-1] (NaN -> W-1,
 * H-1, where covio.geometry.safe_grid sends it), and the source image sampled bilinearly
 * there: torch's grid_sample(bilinear, border, align_corners=True) of covio.losses.warp_sources
 * without the round trip through normalised coordinates. */

/* One row of target pixels (rays rx, ry, rz and depth z, n of them) projected by P (3x4): the
 * unclamped source coordinates u, v, the denominator c2, the sampling coordinates x, y
 * (clamped; NaN -> the last pixel) and whether each clamp passes the gradient (1 strictly
 * inside, else 0). Branch-free, so it vectorizes. */
static void project_row(const float *restrict rx, const float *restrict ry,
                        const float *restrict rz, const float *restrict z, const float *P, int n,
                        int W, int H, float *restrict u, float *restrict v, float *restrict c2,
                        float *restrict x, float *restrict y, float *restrict in_x,
                        float *restrict in_y) {
    const float p0 = P[0], p1 = P[1], p2 = P[2], p3 = P[3], p4 = P[4], p5 = P[5], p6 = P[6],
                p7 = P[7], p8 = P[8], p9 = P[9], p10 = P[10], p11 = P[11];
    const float hx = (float)(W - 1), hy = (float)(H - 1);
    for (int j = 0; j < n; ++j) {
        float X = rx[j] * z[j], Y = ry[j] * z[j], Z = rz[j] * z[j];
        float a = p0 * X + p1 * Y + p2 * Z + p3;
        float b = p4 * X + p5 * Y + p6 * Z + p7;
        float c = p8 * X + p9 * Y + p10 * Z + p11 + 1e-7f;
        float uu = a / c, vv = b / c;
        u[j] = uu;
        v[j] = vv;
        c2[j] = c;
        in_x[j] = (uu > 0.0f && uu < hx) ? 1.0f : 0.0f; /* false for NaN */
        in_y[j] = (vv > 0.0f && vv < hy) ? 1.0f : 0.0f;
        float cx = uu != uu ? hx : uu, cy = vv != vv ? hy : vv;
        cx = cx < 0.0f ? 0.0f : (cx > hx ? hx : cx);
        cy = cy < 0.0f ? 0.0f : (cy > hy ? hy : cy);
        x[j] = cx;
        y[j] = cy;
    }
}

/* Forward of one (scale, sample): sources (S, C, H, W), depth (H*W), rays (3, H*W),
 * projection (S, 3, 4) row-major; writes warped (S, C, H, W). Returns 0, or 1 when out of
 * memory. */
int covio_warp_forward(const float *sources, const float *depth, const float *rays,
                       const float *projection, int S, int C, int H, int W, float *warped) {
    const size_t plane = (size_t)H * W;
    float *buf = malloc(sizeof(float) * 7 * (size_t)W);
    if (!buf) return 1;
    float *u = buf, *v = buf + W, *c2 = buf + 2 * W, *x = buf + 3 * W, *y = buf + 4 * W,
          *in_x = buf + 5 * W, *in_y = buf + 6 * W;
    for (int s = 0; s < S; ++s) {
        const float *src = sources + (size_t)s * C * plane;
        float *out = warped + (size_t)s * C * plane;
        for (int i = 0; i < H; ++i) {
            const size_t row = (size_t)i * W;
            project_row(rays + row, rays + plane + row, rays + 2 * plane + row, depth + row,
                        projection + 12 * s, W, W, H, u, v, c2, x, y, in_x, in_y);
            for (int j = 0; j < W; ++j) {
                int x0 = (int)x[j], y0 = (int)y[j];
                int x1 = x0 + 1 < W ? x0 + 1 : x0, y1 = y0 + 1 < H ? y0 + 1 : y0;
                float wx = x[j] - (float)x0, wy = y[j] - (float)y0;
                float w00 = (1.0f - wx) * (1.0f - wy), w01 = wx * (1.0f - wy);
                float w10 = (1.0f - wx) * wy, w11 = wx * wy;
                size_t i00 = (size_t)y0 * W + x0, i01 = (size_t)y0 * W + x1;
                size_t i10 = (size_t)y1 * W + x0, i11 = (size_t)y1 * W + x1;
                for (int c = 0; c < C; ++c) {
                    const float *val = src + (size_t)c * plane;
                    out[(size_t)c * plane + row + j] =
                        w00 * val[i00] + w01 * val[i01] + w10 * val[i10] + w11 * val[i11];
                }
            }
        }
    }
    free(buf);
    return 0;
}

/* The chain rule of one row from the gradients at the source coordinates (gu, gv) to the
 * depth (added to grad_depth) and the projection (added to acc, 12 sums; a float reduction per
 * row, which the compiler may vectorize, added in double by the caller). */
static void chain_warp_row(const float *restrict gu, const float *restrict gv,
                           const float *restrict u, const float *restrict v,
                           const float *restrict c2, const float *restrict in_x,
                           const float *restrict in_y, const float *restrict rx,
                           const float *restrict ry, const float *restrict rz,
                           const float *restrict z, const float *P, int n,
                           float *restrict grad_depth, float *restrict acc) {
    const float p0 = P[0], p1 = P[1], p2 = P[2], p4 = P[4], p5 = P[5], p6 = P[6], p8 = P[8],
                p9 = P[9], p10 = P[10];
    float a0 = 0, a1 = 0, a2 = 0, a3 = 0, a4 = 0, a5 = 0, a6 = 0, a7 = 0, a8 = 0, a9 = 0,
          a10 = 0, a11 = 0;
#pragma omp simd reduction(+ : a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11)
    for (int j = 0; j < n; ++j) {
        float du = in_x[j] > 0.0f ? gu[j] : 0.0f, dv = in_y[j] > 0.0f ? gv[j] : 0.0f;
        float uu = in_x[j] > 0.0f ? u[j] : 0.0f, vv = in_y[j] > 0.0f ? v[j] : 0.0f;
        /* a pixel whose coordinates both sit on a clamp passes nothing, and its depth and
         * denominator may be non-finite: keep them out of the sums */
        int live = in_x[j] + in_y[j] > 0.0f;
        float inv = live ? 1.0f / c2[j] : 0.0f, depth_j = live ? z[j] : 0.0f;
        float g0 = du * inv, g1 = dv * inv, g2 = -(du * uu + dv * vv) * inv;
        float X = rx[j] * depth_j, Y = ry[j] * depth_j, Z = rz[j] * depth_j;
        float gX = p0 * g0 + p4 * g1 + p8 * g2;
        float gY = p1 * g0 + p5 * g1 + p9 * g2;
        float gZ = p2 * g0 + p6 * g1 + p10 * g2;
        grad_depth[j] += gX * rx[j] + gY * ry[j] + gZ * rz[j];
        a0 += g0 * X; a1 += g0 * Y; a2 += g0 * Z; a3 += g0;
        a4 += g1 * X; a5 += g1 * Y; a6 += g1 * Z; a7 += g1;
        a8 += g2 * X; a9 += g2 * Y; a10 += g2 * Z; a11 += g2;
    }
    acc[0] = a0; acc[1] = a1; acc[2] = a2; acc[3] = a3; acc[4] = a4; acc[5] = a5;
    acc[6] = a6; acc[7] = a7; acc[8] = a8; acc[9] = a9; acc[10] = a10; acc[11] = a11;
}

/* Backward of covio_warp_forward for one (scale, sample): grad_warped (S, C, H, W) ->
 * grad_depth (H*W, overwritten) and grad_projection (S, 3, 4, overwritten; each row's sums
 * added in double). Returns 0, or 1 when out of memory. */
int covio_warp_backward(const float *grad_warped, const float *sources, const float *depth,
                        const float *rays, const float *projection, int S, int C, int H, int W,
                        float *grad_depth, float *grad_projection) {
    const size_t plane = (size_t)H * W;
    float *buf = malloc(sizeof(float) * 9 * (size_t)W);
    if (!buf) return 1;
    float *u = buf, *v = buf + W, *c2 = buf + 2 * W, *x = buf + 3 * W, *y = buf + 4 * W,
          *in_x = buf + 5 * W, *in_y = buf + 6 * W, *gu = buf + 7 * W, *gv = buf + 8 * W;
    memset(grad_depth, 0, sizeof(float) * plane);
    for (int s = 0; s < S; ++s) {
        const float *P = projection + 12 * s;
        const float *src = sources + (size_t)s * C * plane;
        const float *g = grad_warped + (size_t)s * C * plane;
        double total[12] = {0};
        for (int i = 0; i < H; ++i) {
            const size_t row = (size_t)i * W;
            const float *rx = rays + row, *ry = rays + plane + row, *rz = rays + 2 * plane + row;
            project_row(rx, ry, rz, depth + row, P, W, W, H, u, v, c2, x, y, in_x, in_y);
            for (int j = 0; j < W; ++j) {
                int x0 = (int)x[j], y0 = (int)y[j];
                int x1 = x0 + 1 < W ? x0 + 1 : x0, y1 = y0 + 1 < H ? y0 + 1 : y0;
                float wx = x[j] - (float)x0, wy = y[j] - (float)y0;
                size_t i00 = (size_t)y0 * W + x0, i01 = (size_t)y0 * W + x1;
                size_t i10 = (size_t)y1 * W + x0, i11 = (size_t)y1 * W + x1;
                float su = 0.0f, sv = 0.0f;
                for (int c = 0; c < C; ++c) {
                    const float *val = src + (size_t)c * plane;
                    float gc = g[(size_t)c * plane + row + j];
                    float v00 = val[i00], v01 = val[i01], v10 = val[i10], v11 = val[i11];
                    su += gc * ((1.0f - wy) * (v01 - v00) + wy * (v11 - v10));
                    sv += gc * ((1.0f - wx) * (v10 - v00) + wx * (v11 - v01));
                }
                gu[j] = su;
                gv[j] = sv;
            }
            float acc[12];
            chain_warp_row(gu, gv, u, v, c2, in_x, in_y, rx, ry, rz, depth + row, P, W,
                           grad_depth + row, acc);
            for (int k = 0; k < 12; ++k) total[k] += acc[k];
        }
        for (int k = 0; k < 12; ++k) grad_projection[12 * s + k] = (float)total[k];
    }
    free(buf);
    return 0;
}
