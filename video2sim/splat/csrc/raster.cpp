// 2D Gaussian Splatting rasteriser for the CPU: projection, exact tile binning,
// front-to-back compositing and the hand-written backward of all three.
//
// The math is the one of video2sim/splat/reference.py (the specification); read that
// file first. Layout and speed choices:
// - one 16x16 tile is processed by one thread; a row of 16 pixels is one vector of
//   16 lanes (GCC vector extensions: AVX-512 / 2 x AVX2 on float, 2-4 registers on
//   double), so the inner loop is explicit SIMD, including exp();
// - a splat only visits the tile rows its exact support box covers;
// - tiles are binned with an exact ellipse-rectangle test (min of the conic's
//   quadratic over the tile) plus the low-pass filter disc;
// - threads: an own std::thread pool per call with an atomic work counter (no OpenMP,
//   no at::parallel_for); gradients go to per-block buffers (fixed blocks of tiles, so the
//   sums are the same on every run), summed afterwards.
// Everything is templated on the scalar type (float for speed, double for gradcheck).

#include <torch/extension.h>
#if defined(__AVX512F__)
#include <immintrin.h>
#endif

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <thread>
#include <vector>

namespace {

// VIDEO2SIM_SPLAT_PROFILE=1 prints the time of each phase to stderr
struct PhaseTimer {
    bool on = std::getenv("VIDEO2SIM_SPLAT_PROFILE") != nullptr;
    std::chrono::steady_clock::time_point t = std::chrono::steady_clock::now();
    void mark(const char *name) {
        if (!on) return;
        auto now = std::chrono::steady_clock::now();
        std::fprintf(stderr, "  %-14s %8.3f ms\n", name, std::chrono::duration<double, std::milli>(now - t).count());
        t = now;
    }
};

constexpr int TILE = 16;
constexpr double ALPHA_MAX = 0.99;
constexpr double ALPHA_MIN = 1.0 / 255.0;
constexpr double T_MIN = 1e-4;
constexpr double FILTER = 2.0;
constexpr double SUPPORT_MARGIN = 1e-3;
constexpr int NCH = 10;    // output channels: r g b alpha depth nx ny nz distortion median
constexpr int PSTRIDE = 24; // per-splat projected record
// record layout: A(0..2) B(3..5) C(6..8) r2(9..11) m(12,13) opac(14) color(15..17)
//                normal(18..20) depth(21) row0(22) row1(23)
constexpr int GSTRIDE = 21; // per-splat raster gradient record
// gA(0..2) gB(3..5) gC(6..8) gr2(9..11) gm(12,13) gopac(14) gcolor(15..17) gnormal(18..20)

template <typename S> struct VT { typedef S type __attribute__((vector_size(16 * sizeof(S)))); };

template <typename V, typename S> inline __attribute__((always_inline)) V splat(S s) {
    V v;
    for (int i = 0; i < 16; ++i) v[i] = s;
    return v;
}
template <typename V> inline __attribute__((always_inline)) V vmin(V a, V b) { return a < b ? a : b; }
template <typename V> inline __attribute__((always_inline)) V vmax(V a, V b) { return a > b ? a : b; }

// exp for x <= 0, Cephes-style polynomial (rel. error ~2e-7), vectorised.
inline __attribute__((always_inline)) VT<float>::type vexp(VT<float>::type x) {
    typedef VT<float>::type V;
    typedef int32_t VI __attribute__((vector_size(64)));
    x = vmax(x, splat<V>(-87.0f));
    V fx = x * 1.44269504088896341f - 0.5f;
    VI n = __builtin_convertvector(fx, VI); // trunc toward zero = round(x log2 e) for x <= 0
    V nf = __builtin_convertvector(n, V);
    V r = x - nf * 0.693359375f + nf * 2.12194440e-4f;
    V p = splat<V>(1.9875691500E-4f);
    p = p * r + 1.3981999507E-3f;
    p = p * r + 8.3334519073E-3f;
    p = p * r + 4.1665795894E-2f;
    p = p * r + 1.6666665459E-1f;
    p = p * r + 5.0000001201E-1f;
    V y = p * r * r + r + 1.0f;
    VI bits = (n + 127) << 23;
    V scale;
    std::memcpy(&scale, &bits, sizeof(V));
    return y * scale;
}
// 1 / x: on AVX-512 a 14-bit estimate refined by one Newton step (~1 ulp), else a division
inline __attribute__((always_inline)) VT<float>::type vrcp(VT<float>::type x) {
#if defined(__AVX512F__)
    typedef VT<float>::type V;
    V r = (V)_mm512_rcp14_ps((__m512)x);
    return r * (2.0f - x * r);
#else
    return 1.0f / x;
#endif
}
inline __attribute__((always_inline)) VT<double>::type vrcp(VT<double>::type x) { return 1.0 / x; }

inline __attribute__((always_inline)) VT<double>::type vexp(VT<double>::type x) {
    VT<double>::type y;
    for (int i = 0; i < 16; ++i) y[i] = std::exp(x[i]);
    return y;
}

// true when any lane of a comparison result (all-ones / zero lanes) is set
template <typename M> inline __attribute__((always_inline)) bool any_lane(const M &m) {
#if defined(__AVX512F__)
    if constexpr (sizeof(M) == 64) {
        __m512i x;
        std::memcpy(&x, &m, 64);
        return _mm512_test_epi32_mask(x, x) != 0;
    }
#endif
    long long x[sizeof(M) / 8];
    std::memcpy(x, &m, sizeof(M));
    for (unsigned i = 0; i < sizeof(M) / 8; ++i)
        if (x[i]) return true;
    return false;
}

template <typename V> inline __attribute__((always_inline)) V lanes_plus(double base) {
    V v;
    for (int i = 0; i < 16; ++i) v[i] = base + i;
    return v;
}

// Horizontal sum as a tree of half-width shuffles (a plain loop would be 15 dependent
// scalar adds: without -ffast-math the compiler may not reassociate them).
template <typename S, typename V> inline __attribute__((always_inline)) S hsum(const V &v) {
    typedef S V8 __attribute__((vector_size(8 * sizeof(S))));
    typedef S V4 __attribute__((vector_size(4 * sizeof(S))));
    typedef S V2 __attribute__((vector_size(2 * sizeof(S))));
    V8 a = __builtin_shufflevector(v, v, 0, 1, 2, 3, 4, 5, 6, 7) +
           __builtin_shufflevector(v, v, 8, 9, 10, 11, 12, 13, 14, 15);
    V4 b = __builtin_shufflevector(a, a, 0, 1, 2, 3) + __builtin_shufflevector(a, a, 4, 5, 6, 7);
    V2 c = __builtin_shufflevector(b, b, 0, 1) + __builtin_shufflevector(b, b, 2, 3);
    return c[0] + c[1];
}

// raster_bwd's gradient buffers per thread: each sums one fixed block of tiles (repeatable
// sums); two blocks per thread, handed out dynamically, keep the threads evenly busy.
constexpr int BLOCKS_PER_THREAD = 2;

// ---------------------------------------------------------------- thread pool
// Runs fn(thread_id, item) for item in [0, n) on nthreads own threads, items handed out
// dynamically by an atomic counter (tiles have very different costs). fn must not make
// its result depend on which thread ran an item (raster_bwd sums per block, not per thread).
void parallel_items(int nthreads, int64_t n, const std::function<void(int, int64_t)> &fn, int64_t grain = 1) {
    if (n <= 0) return;
    nthreads = std::max(1, std::min<int>(nthreads, (int)((n + grain - 1) / grain)));
    std::atomic<int64_t> next(0);
    auto worker = [&](int tid) {
        while (true) {
            int64_t start = next.fetch_add(grain);
            if (start >= n) break;
            int64_t stop = std::min(n, start + grain);
            for (int64_t i = start; i < stop; ++i) fn(tid, i);
        }
    };
    if (nthreads == 1) {
        worker(0);
        return;
    }
    std::vector<std::thread> pool;
    pool.reserve(nthreads - 1);
    for (int t = 1; t < nthreads; ++t) pool.emplace_back(worker, t);
    worker(0);
    for (auto &th : pool) th.join();
}

// ---------------------------------------------------------------- small 3-vector math
template <typename S> struct V3 {
    S x, y, z;
};
template <typename S> inline V3<S> cross(const V3<S> &a, const V3<S> &b) {
    return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
template <typename S> inline S dot(const V3<S> &a, const V3<S> &b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
template <typename S> inline V3<S> add(const V3<S> &a, const V3<S> &b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
template <typename S> inline V3<S> mul(const V3<S> &a, S s) { return {a.x * s, a.y * s, a.z * s}; }

template <typename S> inline void quat_to_rot(const S *q, S R[3][3], S qn[4], S &qnorm) {
    qnorm = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    S inv = qnorm > 0 ? S(1) / qnorm : S(0);
    S w = q[0] * inv, x = q[1] * inv, y = q[2] * inv, z = q[3] * inv;
    qn[0] = w, qn[1] = x, qn[2] = y, qn[3] = z;
    R[0][0] = 1 - 2 * (y * y + z * z), R[0][1] = 2 * (x * y - w * z), R[0][2] = 2 * (x * z + w * y);
    R[1][0] = 2 * (x * y + w * z), R[1][1] = 1 - 2 * (x * x + z * z), R[1][2] = 2 * (y * z - w * x);
    R[2][0] = 2 * (x * z - w * y), R[2][1] = 2 * (y * z + w * x), R[2][2] = 1 - 2 * (x * x + y * y);
}

// Camera-space surfel: rows of the homography T = K [u | v | p_c] and the normal.
template <typename S> struct Surfel {
    S R[3][3], qn[4], qnorm;
    V3<S> tu, tv, tw, uc, vc, pc, n;
    S facing;
    V3<S> r[3];
};

template <typename S>
inline void make_surfel(const S *mean, const S *quat, const S *scale, const S *Vm, const S *Kmat, Surfel<S> &s) {
    quat_to_rot(quat, s.R, s.qn, s.qnorm);
    V3<S> col[3];
    for (int c = 0; c < 3; ++c) {
        // R_cw * R[:, c]
        col[c] = {Vm[0] * s.R[0][c] + Vm[1] * s.R[1][c] + Vm[2] * s.R[2][c],
                  Vm[4] * s.R[0][c] + Vm[5] * s.R[1][c] + Vm[6] * s.R[2][c],
                  Vm[8] * s.R[0][c] + Vm[9] * s.R[1][c] + Vm[10] * s.R[2][c]};
    }
    s.tu = col[0], s.tv = col[1], s.tw = col[2];
    s.pc = {Vm[0] * mean[0] + Vm[1] * mean[1] + Vm[2] * mean[2] + Vm[3],
            Vm[4] * mean[0] + Vm[5] * mean[1] + Vm[6] * mean[2] + Vm[7],
            Vm[8] * mean[0] + Vm[9] * mean[1] + Vm[10] * mean[2] + Vm[11]};
    s.uc = mul(s.tu, scale[0]);
    s.vc = mul(s.tv, scale[1]);
    s.facing = dot(s.tw, s.pc) > 0 ? S(-1) : S(1);
    s.n = mul(s.tw, s.facing);
    for (int i = 0; i < 3; ++i) {
        const S *k = Kmat + 3 * i;
        s.r[i] = {k[0] * s.uc.x + k[1] * s.uc.y + k[2] * s.uc.z, k[0] * s.vc.x + k[1] * s.vc.y + k[2] * s.vc.z,
                  k[0] * s.pc.x + k[1] * s.pc.y + k[2] * s.pc.z};
    }
}

// Support of a splat: ellipse Q(x, y) <= 0 (Q = h0^2 + h1^2 - k^2 h2^2, h = xA + yB + C)
// plus the filter disc around m. All in double.
struct Support {
    bool valid;
    int x0, x1, y0, y1; // pixel box, inclusive
    double q[6];        // Q = qxx x^2 + 2 qxy xy + qyy y^2 + 2 qx x + 2 qy y + q0
    double mx, my, rf2;
};

inline double quad_at(const double *q, double x, double y) {
    return q[0] * x * x + 2 * q[1] * x * y + q[2] * y * y + 2 * q[3] * x + 2 * q[4] * y + q[5];
}

// Does the support touch the rectangle [x0, x1] x [y0, y1]? (exact; conservative on
// numerically degenerate conics)
inline bool touches(const Support &sp, double x0, double x1, double y0, double y1) {
    double dx = std::max(std::max(x0 - sp.mx, sp.mx - x1), 0.0);
    double dy = std::max(std::max(y0 - sp.my, sp.my - y1), 0.0);
    if (dx * dx + dy * dy <= sp.rf2) return true;
    const double *q = sp.q;
    double det = q[0] * q[2] - q[1] * q[1];
    if (!(q[0] > 0 && q[2] > 0 && det > 0)) return true; // not a proper ellipse: keep
    // unconstrained minimiser
    double cx = (-q[3] * q[2] + q[4] * q[1]) / det;
    double cy = (-q[4] * q[0] + q[3] * q[1]) / det;
    if (cx >= x0 && cx <= x1 && cy >= y0 && cy <= y1) return quad_at(q, cx, cy) <= 0;
    double best = 1e300;
    // horizontal edges: minimise over x
    for (double y : {y0, y1}) {
        double x = std::min(std::max(-(q[1] * y + q[3]) / q[0], x0), x1);
        best = std::min(best, quad_at(q, x, y));
    }
    for (double x : {x0, x1}) {
        double y = std::min(std::max(-(q[1] * x + q[4]) / q[2], y0), y1);
        best = std::min(best, quad_at(q, x, y));
    }
    return best <= 0;
}

template <typename S>
inline Support support_of(const Surfel<S> &s, const V3<S> &A, const V3<S> &B, const V3<S> &C, double mx, double my,
                          double opac, int W, int H, double near) {
    Support sp;
    sp.valid = false;
    sp.x0 = sp.x1 = sp.y0 = sp.y1 = 0;
    if (!(opac > ALPHA_MIN) || !(s.pc.z > near)) return sp;
    double k2 = 2.0 * std::log(255.0 * opac) * (1.0 + SUPPORT_MARGIN) + SUPPORT_MARGIN;
    const V3<S> *r = s.r;
    auto dual = [&](const V3<S> &a, const V3<S> &b) {
        return k2 * ((double)a.x * b.x + (double)a.y * b.y) - (double)a.z * b.z;
    };
    double d = dual(r[2], r[2]);
    if (!(d < 0)) return sp;
    double cx = dual(r[0], r[2]) / d, cy = dual(r[1], r[2]) / d;
    double ex = std::sqrt(std::max(cx * cx - dual(r[0], r[0]) / d, 0.0));
    double ey = std::sqrt(std::max(cy * cy - dual(r[1], r[1]) / d, 0.0));
    double rf = std::sqrt(std::max(k2, 0.0) / FILTER);
    double xmin = std::min(cx - ex, mx - rf), xmax = std::max(cx + ex, mx + rf);
    double ymin = std::min(cy - ey, my - rf), ymax = std::max(cy + ey, my + rf);
    if (!std::isfinite(xmin + xmax + ymin + ymax)) return sp;
    double big = 4.0 * std::max(W, H) + 16;
    auto clampd = [&](double v) { return std::min(std::max(v, -big), big); };
    int x0 = std::max(0, (int)std::ceil(clampd(xmin - 0.5))), x1 = std::min(W - 1, (int)std::floor(clampd(xmax - 0.5)));
    int y0 = std::max(0, (int)std::ceil(clampd(ymin - 0.5))), y1 = std::min(H - 1, (int)std::floor(clampd(ymax - 0.5)));
    if (x0 > x1 || y0 > y1) return sp;
    sp.valid = true;
    sp.x0 = x0, sp.x1 = x1, sp.y0 = y0, sp.y1 = y1;
    double w3[3] = {1.0, 1.0, -k2};
    double a[3] = {A.x, A.y, A.z}, b[3] = {B.x, B.y, B.z}, c[3] = {C.x, C.y, C.z};
    for (int i = 0; i < 6; ++i) sp.q[i] = 0;
    for (int i = 0; i < 3; ++i) {
        sp.q[0] += w3[i] * a[i] * a[i];
        sp.q[1] += w3[i] * a[i] * b[i];
        sp.q[2] += w3[i] * b[i] * b[i];
        sp.q[3] += w3[i] * a[i] * c[i];
        sp.q[4] += w3[i] * b[i] * c[i];
        sp.q[5] += w3[i] * c[i] * c[i];
    }
    sp.mx = mx, sp.my = my, sp.rf2 = rf * rf;
    return sp;
}

// ---------------------------------------------------------------- per-pixel kernel
// The alpha of one splat on one row of 16 pixels; shared by forward and backward so
// that the backward recomputes bit-identical values.
template <typename S> struct RowEval {
    typedef typename VT<S>::type V;
    V u, v, inv, rho3, rho2, G, oG, a, z, dx;
};

template <typename S>
inline __attribute__((always_inline)) void eval_row(const S *p, const typename VT<S>::type &X, S y, RowEval<S> &e) {
    typedef typename VT<S>::type V;
    S cx = y * p[3] + p[6], cy = y * p[4] + p[7], cz = y * p[5] + p[8];
    V hx = X * p[0] + cx, hy = X * p[1] + cy, hz = X * p[2] + cz;
    const S tiny = S(1e-30);
    hz = (hz < tiny && hz > -tiny) ? splat<V>(tiny) : hz;
    e.inv = vrcp(hz);
    e.u = hx * e.inv;
    e.v = hy * e.inv;
    e.rho3 = e.u * e.u + e.v * e.v;
    e.dx = X - p[12];
    S dy = y - p[13];
    e.rho2 = S(FILTER) * (e.dx * e.dx + dy * dy);
    V rho = e.rho3 < e.rho2 ? e.rho3 : e.rho2; // NaN in rho3 falls back to the filter
    e.G = vexp(S(-0.5) * rho);
    e.oG = p[14] * e.G;
    e.a = vmin(e.oG, splat<V>(S(ALPHA_MAX)));
    e.z = p[9] * e.u + p[10] * e.v + p[11];
}

// ---------------------------------------------------------------- projection
template <typename S>
void project_all(int64_t N, const S *means, const S *quats, const S *scales, const S *opac, const S *colors,
                 const S *Vm, const S *Kmat, int W, int H, double near, S *proj, std::vector<Support> &sup,
                 int nthreads) {
    parallel_items(
        nthreads, N,
        [&](int, int64_t i) {
            Surfel<S> s;
            make_surfel(means + 3 * i, quats + 4 * i, scales + 2 * i, Vm, Kmat, s);
            V3<S> A = cross(s.r[1], s.r[2]), B = cross(s.r[2], s.r[0]), C = cross(s.r[0], s.r[1]);
            S d = s.r[2].x * s.r[2].x + s.r[2].y * s.r[2].y - s.r[2].z * s.r[2].z;
            S mx = (s.r[0].x * s.r[2].x + s.r[0].y * s.r[2].y - s.r[0].z * s.r[2].z) / d;
            S my = (s.r[1].x * s.r[2].x + s.r[1].y * s.r[2].y - s.r[1].z * s.r[2].z) / d;
            S *p = proj + PSTRIDE * i;
            p[0] = A.x, p[1] = A.y, p[2] = A.z, p[3] = B.x, p[4] = B.y, p[5] = B.z, p[6] = C.x, p[7] = C.y,
            p[8] = C.z;
            p[9] = s.r[2].x, p[10] = s.r[2].y, p[11] = s.r[2].z;
            p[12] = mx, p[13] = my, p[14] = opac[i];
            p[15] = colors[3 * i], p[16] = colors[3 * i + 1], p[17] = colors[3 * i + 2];
            p[18] = s.n.x, p[19] = s.n.y, p[20] = s.n.z;
            p[21] = s.pc.z;
            sup[i] = support_of(s, A, B, C, (double)mx, (double)my, (double)opac[i], W, H, near);
            p[22] = sup[i].y0, p[23] = sup[i].y1;
        },
        256);
}

// Tile lists: offsets [ntiles + 1], ids sorted front to back (centre depth, then id).
template <typename S>
void bin_tiles(int64_t N, const S *proj, const std::vector<Support> &sup, int W, int H, int nthreads,
               std::vector<int32_t> &offsets, std::vector<int32_t> &ids) {
    const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE, nt = tw * th;
    std::vector<int64_t> cnt(N + 1, 0);
    // tiles of each splat, found once: a splat with a single-tile box needs no test
    std::vector<std::vector<int32_t>> per_chunk((N + 511) / 512);
    parallel_items(
        nthreads, (int64_t)per_chunk.size(),
        [&](int, int64_t ch) {
            std::vector<int32_t> &out = per_chunk[ch];
            for (int64_t i = ch * 512; i < std::min<int64_t>(N, ch * 512 + 512); ++i) {
                const Support &sp = sup[i];
                if (!sp.valid) continue;
                const int tx0 = sp.x0 / TILE, tx1 = sp.x1 / TILE, ty0 = sp.y0 / TILE, ty1 = sp.y1 / TILE;
                const bool single = tx0 == tx1 && ty0 == ty1;
                for (int ty = ty0; ty <= ty1; ++ty)
                    for (int tx = tx0; tx <= tx1; ++tx)
                        if (single || touches(sp, tx * TILE, tx * TILE + TILE, ty * TILE, ty * TILE + TILE)) {
                            out.push_back(ty * tw + tx);
                            cnt[i + 1]++;
                        }
            }
        });
    for (int64_t i = 0; i < N; ++i) cnt[i + 1] += cnt[i];
    const int64_t M = cnt[N];
    std::vector<int32_t> pair_tile(M);
    for (size_t ch = 0; ch < per_chunk.size(); ++ch)
        if (!per_chunk[ch].empty())
            std::memcpy(pair_tile.data() + cnt[std::min<int64_t>(N, (int64_t)ch * 512)], per_chunk[ch].data(),
                        per_chunk[ch].size() * sizeof(int32_t));
    offsets.assign(nt + 1, 0);
    for (int64_t k = 0; k < M; ++k) offsets[pair_tile[k] + 1]++;
    for (int t = 0; t < nt; ++t) offsets[t + 1] += offsets[t];
    // one global sort by (centre depth, index) -- the reference's stable argsort -- then a
    // stable counting sort by tile leaves every tile's list front to back
    std::vector<std::pair<S, int32_t>> order;
    order.reserve(N);
    for (int64_t i = 0; i < N; ++i)
        if (cnt[i + 1] > cnt[i]) order.emplace_back(proj[PSTRIDE * i + 21], (int32_t)i);
    std::sort(order.begin(), order.end());
    ids.assign(M, 0);
    std::vector<int32_t> fill(offsets.begin(), offsets.end() - 1);
    for (const auto &o : order) {
        const int32_t i = o.second;
        for (int64_t k = cnt[i]; k < cnt[i + 1]; ++k) ids[fill[pair_tile[k]]++] = i;
    }
}

// ---------------------------------------------------------------- forward raster
template <typename S>
void raster_fwd(const S *proj, const std::vector<int32_t> &offsets, const std::vector<int32_t> &ids, int W, int H,
                const S *bg, S *img, S *aux, int nthreads) {
    typedef typename VT<S>::type V;
    const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE;
    const int64_t HW = (int64_t)H * W;
    parallel_items(nthreads, (int64_t)tw * th, [&](int, int64_t t) {
        const int tx = t % tw, ty = t / tw;
        const int x0 = tx * TILE, y0 = ty * TILE;
        const int nrows = std::min(TILE, H - y0), ncols = std::min(TILE, W - x0);
        V T[TILE], cr[TILE], cg[TILE], cb[TILE], acc[TILE], dep[TILE], nx[TILE], ny[TILE], nz[TILE], dist[TILE],
            med[TILE], medi[TILE], last[TILE], done[TILE];
        const V X = lanes_plus<V>(x0 + 0.5);
        const V lane_ok = lanes_plus<V>(0.0) < splat<V>(S(ncols)) ? splat<V>(S(0)) : splat<V>(S(1));
        for (int r = 0; r < TILE; ++r) {
            T[r] = splat<V>(S(1));
            cr[r] = cg[r] = cb[r] = acc[r] = dep[r] = nx[r] = ny[r] = nz[r] = dist[r] = med[r] = splat<V>(S(0));
            medi[r] = last[r] = splat<V>(S(-1));
            done[r] = lane_ok; // 1 = done (also lanes outside the image)
        }
        int alive_rows = nrows;
        bool row_alive[TILE];
        for (int r = 0; r < TILE; ++r) row_alive[r] = r < nrows;
        const int32_t beg = offsets[t], end = offsets[t + 1];
        for (int32_t k = beg; k < end && alive_rows > 0; ++k) {
            const S *p = proj + PSTRIDE * (int64_t)ids[k];
            if (k + 2 < end) { // records are gathered by id: hide the cache misses
                const S *pn = proj + PSTRIDE * (int64_t)ids[k + 2];
                __builtin_prefetch(pn);
                __builtin_prefetch(pn + PSTRIDE - 1);
            }
            const int r0 = std::max(0, (int)p[22] - y0), r1 = std::min(nrows - 1, (int)p[23] - y0);
            const S pos = S(k - beg);
            for (int r = r0; r <= r1; ++r) {
                if (!row_alive[r]) continue;
                RowEval<S> e;
                eval_row<S>(p, X, S(y0 + r + 0.5), e);
                const V Tn = T[r] * (S(1) - e.a);
                auto cand = (e.a >= S(ALPHA_MIN)) & (done[r] == S(0));
                if (!any_lane(cand)) continue; // the splat misses this row of the tile
                auto stop = cand & (Tn < S(T_MIN));
                auto inc = cand & (Tn >= S(T_MIN));
                done[r] = stop ? splat<V>(S(1)) : done[r];
                const V w = inc ? e.a * T[r] : splat<V>(S(0));
                cr[r] += w * p[15];
                cg[r] += w * p[16];
                cb[r] += w * p[17];
                nx[r] += w * p[18];
                ny[r] += w * p[19];
                nz[r] += w * p[20];
                dist[r] += S(2) * w * (e.z * acc[r] - dep[r]);
                acc[r] += w;
                dep[r] += w * e.z;
                auto ismed = inc & (T[r] > S(0.5));
                med[r] = ismed ? e.z : med[r];
                medi[r] = ismed ? splat<V>(pos) : medi[r];
                last[r] = inc ? splat<V>(pos) : last[r];
                T[r] = inc ? Tn : T[r];
                if (any_lane(stop) && !any_lane(done[r] == S(0))) { // every pixel of the row is done
                    row_alive[r] = false;
                    --alive_rows;
                }
            }
        }
        for (int r = 0; r < nrows; ++r) {
            const int64_t o = (int64_t)(y0 + r) * W + x0;
            const V Tb = T[r];
            V rr = cr[r] + Tb * bg[0], gg = cg[r] + Tb * bg[1], bb = cb[r] + Tb * bg[2];
            const V vals[NCH] = {rr, gg, bb, acc[r], dep[r], nx[r], ny[r], nz[r], dist[r], med[r]};
            for (int c = 0; c < NCH; ++c)
                for (int i = 0; i < ncols; ++i) img[c * HW + o + i] = vals[c][i];
            for (int i = 0; i < ncols; ++i) {
                aux[o + i] = Tb[i];
                aux[HW + o + i] = last[r][i];
                aux[2 * HW + o + i] = medi[r][i];
            }
        }
    });
}

// ---------------------------------------------------------------- backward raster
template <typename S>
void raster_bwd(const S *proj, const std::vector<int32_t> &offsets, const std::vector<int32_t> &ids, int W, int H,
                const S *bg, const S *img, const S *aux, const S *gimg, int64_t N, std::vector<std::vector<S>> &gbuf,
                int nthreads) {
    typedef typename VT<S>::type V;
    const int tw = (W + TILE - 1) / TILE, th = (H + TILE - 1) / TILE;
    const int64_t HW = (int64_t)H * W;
    auto tile = [&](S *gout, int64_t t) {
        const int tx = t % tw, ty = t / tw;
        const int x0 = tx * TILE, y0 = ty * TILE;
        const int nrows = std::min(TILE, H - y0), ncols = std::min(TILE, W - x0);
        const V X = lanes_plus<V>(x0 + 0.5);
        // per-row state, loaded from the forward pass and the incoming gradients
        V T[TILE], Ssuf[TILE], Wsuf[TILE], Zsuf[TILE], last[TILE], medi[TILE], Atot[TILE], Dtot[TILE];
        V g[NCH][TILE];
        S row_last[TILE];
        S tile_last = -1;
        for (int r = 0; r < TILE; ++r) {
            T[r] = Ssuf[r] = Wsuf[r] = Zsuf[r] = Atot[r] = Dtot[r] = splat<V>(S(0));
            last[r] = medi[r] = splat<V>(S(-1));
            for (int c = 0; c < NCH; ++c) g[c][r] = splat<V>(S(0));
            row_last[r] = -1;
            if (r >= nrows) continue;
            const int64_t o = (int64_t)(y0 + r) * W + x0;
            for (int i = 0; i < ncols; ++i) {
                T[r][i] = aux[o + i];
                last[r][i] = aux[HW + o + i];
                medi[r][i] = aux[2 * HW + o + i];
                Atot[r][i] = img[3 * HW + o + i];
                Dtot[r][i] = img[4 * HW + o + i];
                for (int c = 0; c < NCH; ++c) g[c][r][i] = gimg[c * HW + o + i];
                row_last[r] = std::max(row_last[r], last[r][i]);
            }
            tile_last = std::max(tile_last, row_last[r]);
            // background term rgb += T_final * bg acts like one more splat behind all
            Ssuf[r] = T[r] * (g[0][r] * bg[0] + g[1][r] * bg[1] + g[2][r] * bg[2]);
        }
        const int32_t beg = offsets[t];
        for (int32_t k = beg + (int32_t)tile_last; k >= beg; --k) {
            const int64_t sid = ids[k];
            const S *p = proj + PSTRIDE * sid;
            if (k - 2 >= beg) {
                const int64_t sn = ids[k - 2];
                __builtin_prefetch(proj + PSTRIDE * sn);
                __builtin_prefetch(proj + PSTRIDE * sn + PSTRIDE - 1);
                __builtin_prefetch(gout + GSTRIDE * sn, 1);
                __builtin_prefetch(gout + GSTRIDE * sn + GSTRIDE - 1, 1);
            }
            const int r0 = std::max(0, (int)p[22] - y0), r1 = std::min(nrows - 1, (int)p[23] - y0);
            const S pos = S(k - beg);
            V gA0 = splat<V>(S(0)), gA1 = gA0, gA2 = gA0, gB0 = gA0, gB1 = gA0, gB2 = gA0, gC0 = gA0, gC1 = gA0,
              gC2 = gA0, gr20 = gA0, gr21 = gA0, gr22 = gA0, gmx = gA0, gmy = gA0, go = gA0, gcr = gA0, gcg = gA0,
              gcb = gA0, gnx = gA0, gny = gA0, gnz = gA0;
            bool any = false;
            for (int r = r0; r <= r1; ++r) {
                if (pos > row_last[r]) continue;
                RowEval<S> e;
                const S y = S(y0 + r + 0.5);
                eval_row<S>(p, X, y, e);
                auto inc = (e.a >= S(ALPHA_MIN)) & (last[r] >= pos);
                if (!any_lane(inc)) continue; // no pixel of this row took the splat
                const V inv_1ma = vrcp(S(1) - e.a);
                const V Ti = inc ? T[r] * inv_1ma : T[r];
                const V w = inc ? e.a * Ti : splat<V>(S(0));
                const V Wk = Atot[r] - Wsuf[r] - w; // sum_{j<k} w_j
                const V Mk = Dtot[r] - Zsuf[r] - w * e.z; // sum_{j<k} w_j z_j
                const V gdist_w = S(2) * (e.z * Wk - Mk) + S(2) * (Zsuf[r] - e.z * Wsuf[r]);
                const V gw = g[0][r] * p[15] + g[1][r] * p[16] + g[2][r] * p[17] + g[5][r] * p[18] + g[6][r] * p[19] +
                             g[7][r] * p[20] + g[3][r] + g[4][r] * e.z + g[8][r] * gdist_w;
                V galpha = Ti * gw - Ssuf[r] * inv_1ma;
                V gz = g[4][r] * w + g[8][r] * (S(2) * w * (Wk - Wsuf[r]));
                gz = (medi[r] == pos) ? gz + g[9][r] : gz;
                galpha = inc ? galpha : splat<V>(S(0));
                gz = inc ? gz : splat<V>(S(0));
                Ssuf[r] += w * gw;
                Wsuf[r] += w;
                Zsuf[r] += w * e.z;
                T[r] = Ti;
                any = true;
                // alpha = min(0.99, o G); G = exp(-rho / 2)
                const V goG = e.oG > S(ALPHA_MAX) ? splat<V>(S(0)) : galpha;
                go += goG * e.G;
                const V grho = S(-0.5) * e.G * p[14] * goG;
                auto use3 = e.rho3 < e.rho2;
                V gu = use3 ? S(2) * e.u * grho : splat<V>(S(0));
                V gv = use3 ? S(2) * e.v * grho : splat<V>(S(0));
                const V gr2d = use3 ? splat<V>(S(0)) : grho;
                gmx += S(-2 * FILTER) * e.dx * gr2d;
                gmy += S(-2 * FILTER) * (y - p[13]) * gr2d;
                // z = r2 . (u, v, 1)
                gu += gz * p[9];
                gv += gz * p[10];
                gr20 += gz * e.u;
                gr21 += gz * e.v;
                gr22 += gz;
                // u = hx / hz, v = hy / hz
                const V ghx = gu * e.inv, ghy = gv * e.inv, ghz = -(gu * e.u + gv * e.v) * e.inv;
                gA0 += X * ghx, gA1 += X * ghy, gA2 += X * ghz;
                gB0 += y * ghx, gB1 += y * ghy, gB2 += y * ghz;
                gC0 += ghx, gC1 += ghy, gC2 += ghz;
                gcr += g[0][r] * w, gcg += g[1][r] * w, gcb += g[2][r] * w;
                gnx += g[5][r] * w, gny += g[6][r] * w, gnz += g[7][r] * w;
            }
            if (!any) continue;
            S *go_ = gout + GSTRIDE * sid;
            const V *accs[GSTRIDE] = {&gA0, &gA1, &gA2, &gB0, &gB1, &gB2, &gC0, &gC1, &gC2, &gr20, &gr21,
                                      &gr22, &gmx, &gmy, &go, &gcr, &gcg, &gcb, &gnx, &gny, &gnz};
            for (int c = 0; c < GSTRIDE; ++c) go_[c] += hsum<S>(*accs[c]);
        }
    };
    // Each buffer gbuf[b] takes one contiguous block of tiles, of about equal cost (the splats
    // binned there, plus one per tile), in tile order: which tiles a buffer sums, and in what
    // order, is the same on every run. (Tiles handed out one by one to whichever thread was
    // free made the sums' order, and so a whole optimisation, differ between runs.)
    const int64_t ntl = (int64_t)tw * th;
    const int nb = std::max(1, std::min<int>((int)gbuf.size(), (int)ntl));
    std::vector<int64_t> cut(nb + 1, ntl);
    cut[0] = 0;
    const double total = double(offsets[ntl]) + double(ntl);
    int64_t t = 0;
    for (int b = 1; b < nb; ++b) {
        while (t < ntl && double(offsets[t]) + double(t) < total * b / nb) ++t;
        cut[b] = t;
    }
    parallel_items(nthreads, nb, [&](int, int64_t b) {
        for (int64_t k = cut[b]; k < cut[b + 1]; ++k) tile(gbuf[b].data(), k);
    });
}

// ---------------------------------------------------------------- backward projection
template <typename S>
void project_bwd(int64_t N, const S *means, const S *quats, const S *scales, const S *Vm, const S *Kmat,
                 const S *graster, S *gmeans, S *gquats, S *gscales, S *gopac, S *gcolors, S *gview, int nthreads) {
    const int nchunks = std::max(1, std::min<int>(nthreads, (int)((N + 1023) / 1024)));
    std::vector<std::vector<S>> gv(nchunks, std::vector<S>(12, S(0)));
    const int64_t per = (N + nchunks - 1) / nchunks;
    parallel_items(nthreads, nchunks, [&](int, int64_t ch) {
        S *gvm = gv[ch].data();
        for (int64_t i = ch * per; i < std::min(N, (ch + 1) * per); ++i) {
            const S *gr = graster + GSTRIDE * i;
            Surfel<S> s;
            make_surfel(means + 3 * i, quats + 4 * i, scales + 2 * i, Vm, Kmat, s);
            const V3<S> *r = s.r;
            V3<S> gA{gr[0], gr[1], gr[2]}, gB{gr[3], gr[4], gr[5]}, gC{gr[6], gr[7], gr[8]};
            V3<S> gr0 = add(cross(gB, r[2]), cross(r[1], gC));
            V3<S> gr1 = add(cross(r[2], gA), cross(gC, r[0]));
            V3<S> gr2 = add(add(cross(gA, r[1]), cross(r[0], gB)), V3<S>{gr[9], gr[10], gr[11]});
            // filter centre m_i = r_i^T D r2 / r2^T D r2
            const S d = r[2].x * r[2].x + r[2].y * r[2].y - r[2].z * r[2].z;
            const V3<S> Dr2{r[2].x, r[2].y, -r[2].z}, Dr0{r[0].x, r[0].y, -r[0].z}, Dr1{r[1].x, r[1].y, -r[1].z};
            const S m0 = dot(r[0], Dr2) / d, m1 = dot(r[1], Dr2) / d;
            const S gm0 = gr[12], gm1 = gr[13];
            gr0 = add(gr0, mul(Dr2, gm0 / d));
            gr1 = add(gr1, mul(Dr2, gm1 / d));
            gr2 = add(gr2, mul(add(Dr0, mul(Dr2, -2 * m0)), gm0 / d));
            gr2 = add(gr2, mul(add(Dr1, mul(Dr2, -2 * m1)), gm1 / d));
            // T = K M, M = [uc vc pc]: g_M = K^T g_T; row i of T is (K_i.uc, K_i.vc, K_i.pc)
            const V3<S> gT[3] = {gr0, gr1, gr2};
            V3<S> guc{0, 0, 0}, gvc{0, 0, 0}, gpc{0, 0, 0};
            for (int i = 0; i < 3; ++i) {
                const S *k = Kmat + 3 * i;
                guc = add(guc, V3<S>{k[0] * gT[i].x, k[1] * gT[i].x, k[2] * gT[i].x});
                gvc = add(gvc, V3<S>{k[0] * gT[i].y, k[1] * gT[i].y, k[2] * gT[i].y});
                gpc = add(gpc, V3<S>{k[0] * gT[i].z, k[1] * gT[i].z, k[2] * gT[i].z});
            }
            const S su = scales[2 * i], sv = scales[2 * i + 1];
            gscales[2 * i] = dot(s.tu, guc);
            gscales[2 * i + 1] = dot(s.tv, gvc);
            const V3<S> gtu = mul(guc, su), gtv = mul(gvc, sv), gtw = mul(V3<S>{gr[18], gr[19], gr[20]}, s.facing);
            // camera axes t = R_cw R[:, c]; p_c = R_cw p + t
            const V3<S> gcol[3] = {gtu, gtv, gtw};
            S G[3][3]; // dL/dR (quaternion rotation)
            for (int c = 0; c < 3; ++c) {
                G[0][c] = Vm[0] * gcol[c].x + Vm[4] * gcol[c].y + Vm[8] * gcol[c].z;
                G[1][c] = Vm[1] * gcol[c].x + Vm[5] * gcol[c].y + Vm[9] * gcol[c].z;
                G[2][c] = Vm[2] * gcol[c].x + Vm[6] * gcol[c].y + Vm[10] * gcol[c].z;
            }
            const S *mp = means + 3 * i;
            gmeans[3 * i] = Vm[0] * gpc.x + Vm[4] * gpc.y + Vm[8] * gpc.z;
            gmeans[3 * i + 1] = Vm[1] * gpc.x + Vm[5] * gpc.y + Vm[9] * gpc.z;
            gmeans[3 * i + 2] = Vm[2] * gpc.x + Vm[6] * gpc.y + Vm[10] * gpc.z;
            // viewmat: R_cw gets g_t R[:, c]^T for each axis and g_pc p^T; t gets g_pc
            const S gpcv[3] = {gpc.x, gpc.y, gpc.z};
            for (int a = 0; a < 3; ++a) {
                for (int b = 0; b < 3; ++b) {
                    S acc = gpcv[a] * mp[b];
                    for (int c = 0; c < 3; ++c) {
                        const S gc = a == 0 ? gcol[c].x : (a == 1 ? gcol[c].y : gcol[c].z);
                        acc += gc * s.R[b][c];
                    }
                    gvm[4 * a + b] += acc;
                }
                gvm[4 * a + 3] += gpcv[a];
            }
            // R(q_n) -> q_n -> q
            const S w = s.qn[0], x = s.qn[1], y = s.qn[2], z = s.qn[3];
            S gq[4];
            gq[0] = 2 * (x * (G[2][1] - G[1][2]) + y * (G[0][2] - G[2][0]) + z * (G[1][0] - G[0][1]));
            gq[1] = 2 * (-2 * x * (G[1][1] + G[2][2]) + y * (G[0][1] + G[1][0]) + z * (G[0][2] + G[2][0]) +
                         w * (G[2][1] - G[1][2]));
            gq[2] = 2 * (x * (G[0][1] + G[1][0]) - 2 * y * (G[0][0] + G[2][2]) + z * (G[1][2] + G[2][1]) +
                         w * (G[0][2] - G[2][0]));
            gq[3] = 2 * (x * (G[0][2] + G[2][0]) + y * (G[1][2] + G[2][1]) - 2 * z * (G[0][0] + G[1][1]) +
                         w * (G[1][0] - G[0][1]));
            const S proj_q = gq[0] * w + gq[1] * x + gq[2] * y + gq[3] * z;
            const S invn = s.qnorm > 0 ? S(1) / s.qnorm : S(0);
            for (int c = 0; c < 4; ++c) gquats[4 * i + c] = (gq[c] - s.qn[c] * proj_q) * invn;
            gopac[i] = gr[14];
            gcolors[3 * i] = gr[15], gcolors[3 * i + 1] = gr[16], gcolors[3 * i + 2] = gr[17];
        }
    });
    for (int c = 0; c < 16; ++c) gview[c] = 0;
    for (auto &g : gv)
        for (int c = 0; c < 12; ++c) gview[c] += g[c];
}

void check_inputs(const torch::Tensor &means, const torch::Tensor &quats, const torch::Tensor &scales,
                  const torch::Tensor &opac, const torch::Tensor &colors, const torch::Tensor &viewmat,
                  const torch::Tensor &K, const torch::Tensor &bg) {
    const int64_t N = means.size(0);
    TORCH_CHECK(means.dim() == 2 && means.size(1) == 3, "means must be [N, 3]");
    TORCH_CHECK(quats.dim() == 2 && quats.size(0) == N && quats.size(1) == 4, "quats must be [N, 4]");
    TORCH_CHECK(scales.dim() == 2 && scales.size(0) == N && scales.size(1) == 2, "scales must be [N, 2]");
    TORCH_CHECK(opac.dim() == 1 && opac.size(0) == N, "opacities must be [N]");
    TORCH_CHECK(colors.dim() == 2 && colors.size(0) == N && colors.size(1) == 3, "colors must be [N, 3]");
    TORCH_CHECK(viewmat.numel() == 16 && K.numel() == 9 && bg.numel() == 3, "viewmat [4,4], K [3,3], bg [3]");
    for (auto *t : {&means, &quats, &scales, &opac, &colors, &viewmat, &K, &bg}) {
        TORCH_CHECK(t->is_contiguous() && t->device().is_cpu(), "inputs must be contiguous CPU tensors");
        TORCH_CHECK(t->scalar_type() == means.scalar_type(), "all inputs must have the same dtype");
    }
}

} // namespace

// forward(means [N,3], quats [N,4], scales [N,2], opac [N], colors [N,3], viewmat [4,4],
//         K [3,3], bg [3], W, H, near, nthreads)
//   -> img [10, H, W] (r g b alpha depth nx ny nz distortion median),
//      aux [3, H, W] (final T, index of the last contributing splat in the tile list,
//                     index of the median splat), proj [N, 24], offsets [ntiles+1] int32,
//      ids [M] int32
std::vector<torch::Tensor> forward(torch::Tensor means, torch::Tensor quats, torch::Tensor scales,
                                   torch::Tensor opac, torch::Tensor colors, torch::Tensor viewmat,
                                   torch::Tensor K, torch::Tensor bg, int64_t W, int64_t H, double near,
                                   int64_t nthreads) {
    check_inputs(means, quats, scales, opac, colors, viewmat, K, bg);
    const int64_t N = means.size(0);
    auto opts = means.options();
    // every entry is written below (all pixels of all tiles, all records)
    torch::Tensor img = torch::empty({NCH, H, W}, opts);
    torch::Tensor aux = torch::empty({3, H, W}, opts);
    torch::Tensor proj = torch::empty({N, PSTRIDE}, opts);
    std::vector<int32_t> offsets, ids;
    AT_DISPATCH_FLOATING_TYPES(means.scalar_type(), "splat_forward", [&] {
        PhaseTimer pt;
        std::vector<Support> sup(N);
        project_all<scalar_t>(N, means.data_ptr<scalar_t>(), quats.data_ptr<scalar_t>(), scales.data_ptr<scalar_t>(),
                              opac.data_ptr<scalar_t>(), colors.data_ptr<scalar_t>(), viewmat.data_ptr<scalar_t>(),
                              K.data_ptr<scalar_t>(), (int)W, (int)H, near, proj.data_ptr<scalar_t>(), sup,
                              (int)nthreads);
        pt.mark("project");
        bin_tiles<scalar_t>(N, proj.data_ptr<scalar_t>(), sup, (int)W, (int)H, (int)nthreads, offsets, ids);
        pt.mark("bin");
        raster_fwd<scalar_t>(proj.data_ptr<scalar_t>(), offsets, ids, (int)W, (int)H, bg.data_ptr<scalar_t>(),
                             img.data_ptr<scalar_t>(), aux.data_ptr<scalar_t>(), (int)nthreads);
        pt.mark("raster fwd");
    });
    auto iopts = torch::TensorOptions().dtype(torch::kInt32);
    torch::Tensor toff = torch::from_blob(offsets.data(), {(int64_t)offsets.size()}, iopts).clone();
    torch::Tensor tids = torch::from_blob(ids.data(), {(int64_t)ids.size()}, iopts).clone();
    return {img, aux, proj, toff, tids};
}

// backward(grad_img [10,H,W], saved inputs and forward outputs) ->
//   g_means [N,3], g_quats [N,4], g_scales [N,2], g_opac [N], g_colors [N,3], g_viewmat [4,4]
std::vector<torch::Tensor> backward(torch::Tensor gimg, torch::Tensor means, torch::Tensor quats,
                                    torch::Tensor scales, torch::Tensor opac, torch::Tensor colors,
                                    torch::Tensor viewmat, torch::Tensor K, torch::Tensor bg, int64_t W, int64_t H,
                                    torch::Tensor img, torch::Tensor aux, torch::Tensor proj, torch::Tensor toff,
                                    torch::Tensor tids, int64_t nthreads) {
    check_inputs(means, quats, scales, opac, colors, viewmat, K, bg);
    TORCH_CHECK(gimg.is_contiguous() && gimg.scalar_type() == means.scalar_type(), "grad must be contiguous");
    const int64_t N = means.size(0);
    auto opts = means.options();
    torch::Tensor gmeans = torch::zeros({N, 3}, opts), gquats = torch::zeros({N, 4}, opts),
                  gscales = torch::zeros({N, 2}, opts), gopac = torch::zeros({N}, opts),
                  gcolors = torch::zeros({N, 3}, opts), gview = torch::zeros({4, 4}, opts);
    std::vector<int32_t> offsets(toff.data_ptr<int32_t>(), toff.data_ptr<int32_t>() + toff.numel());
    std::vector<int32_t> ids(tids.data_ptr<int32_t>(), tids.data_ptr<int32_t>() + tids.numel());
    AT_DISPATCH_FLOATING_TYPES(means.scalar_type(), "splat_backward", [&] {
        PhaseTimer pt;
        const int nt = std::max<int>(1, (int)nthreads);
        const int nbuf = nt == 1 ? 1 : BLOCKS_PER_THREAD * nt;  // raster_bwd's blocks
        std::vector<std::vector<scalar_t>> gbuf(nbuf, std::vector<scalar_t>(GSTRIDE * N, scalar_t(0)));
        raster_bwd<scalar_t>(proj.data_ptr<scalar_t>(), offsets, ids, (int)W, (int)H, bg.data_ptr<scalar_t>(),
                             img.data_ptr<scalar_t>(), aux.data_ptr<scalar_t>(), gimg.data_ptr<scalar_t>(), N, gbuf, nt);
        pt.mark("raster bwd");
        for (int t = 1; t < nbuf; ++t) {
            scalar_t *a = gbuf[0].data();
            const scalar_t *b = gbuf[t].data();
            for (int64_t i = 0; i < GSTRIDE * N; ++i) a[i] += b[i];
        }
        project_bwd<scalar_t>(N, means.data_ptr<scalar_t>(), quats.data_ptr<scalar_t>(), scales.data_ptr<scalar_t>(),
                              viewmat.data_ptr<scalar_t>(), K.data_ptr<scalar_t>(), gbuf[0].data(),
                              gmeans.data_ptr<scalar_t>(), gquats.data_ptr<scalar_t>(), gscales.data_ptr<scalar_t>(),
                              gopac.data_ptr<scalar_t>(), gcolors.data_ptr<scalar_t>(), gview.data_ptr<scalar_t>(), nt);
        pt.mark("project bwd");
    });
    return {gmeans, gquats, gscales, gopac, gcolors, gview};
}

// Separable 'same' convolution of x [C, H, W] with a 1D kernel k [taps] (odd) along W
// then H, zero padding. With a symmetric kernel the operation is self-adjoint, so the
// same call gives the backward (used for the SSIM windows).
torch::Tensor blur_separable(torch::Tensor x, torch::Tensor k, int64_t nthreads) {
    TORCH_CHECK(x.dim() == 3 && x.is_contiguous() && x.device().is_cpu(), "x must be a contiguous [C, H, W] CPU tensor");
    TORCH_CHECK(k.dim() == 1 && k.size(0) % 2 == 1 && k.scalar_type() == x.scalar_type(), "k must be [odd taps]");
    const int64_t C = x.size(0), H = x.size(1), W = x.size(2), R = k.size(0) / 2;
    torch::Tensor tmp = torch::empty_like(x), out = torch::empty_like(x);
    AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "blur_separable", [&] {
        const scalar_t *kp = k.data_ptr<scalar_t>();
        const scalar_t *xp = x.data_ptr<scalar_t>();
        scalar_t *tp = tmp.data_ptr<scalar_t>(), *op = out.data_ptr<scalar_t>();
        // rows of all channels: horizontal pass
        parallel_items((int)nthreads, C * H, [&](int, int64_t row) {
            const scalar_t *__restrict__ in = xp + row * W;
            scalar_t *__restrict__ o = tp + row * W;
            for (int64_t i = 0; i < W; ++i) o[i] = 0;
            for (int64_t j = -R; j <= R; ++j) {
                const scalar_t g = kp[j + R];
                const int64_t lo = std::max<int64_t>(0, -j), hi = std::min<int64_t>(W, W - j);
                for (int64_t i = lo; i < hi; ++i) o[i] += g * in[i + j];
            }
        }, 16);
        // vertical pass
        parallel_items((int)nthreads, C * H, [&](int, int64_t row) {
            const int64_t c = row / H, y = row % H;
            scalar_t *__restrict__ o = op + row * W;
            for (int64_t i = 0; i < W; ++i) o[i] = 0;
            for (int64_t j = -R; j <= R; ++j) {
                const int64_t yy = y + j;
                if (yy < 0 || yy >= H) continue;
                const scalar_t g = kp[j + R];
                const scalar_t *__restrict__ in = tp + (c * H + yy) * W;
                for (int64_t i = 0; i < W; ++i) o[i] += g * in[i];
            }
        }, 16);
    });
    return out;
}

// Mean SSIM of a, b [C, H, W] with the separable window k, and the per-pixel
// sensitivities of the mean w.r.t. the window statistics of a (mu_a, E[a^2], E[ab]),
// from which ssim_backward builds d mean / d a with three more blurs.
std::vector<torch::Tensor> ssim_forward(torch::Tensor a, torch::Tensor b, torch::Tensor k, double c1, double c2,
                                        int64_t nthreads) {
    TORCH_CHECK(a.sizes() == b.sizes() && a.dim() == 3 && a.is_contiguous() && b.is_contiguous(), "a, b: [C, H, W]");
    const int64_t n = a.numel();
    torch::Tensor st = torch::empty({5 * a.size(0), a.size(1), a.size(2)}, a.options());
    torch::Tensor d = torch::empty({3, a.size(0), a.size(1), a.size(2)}, a.options());
    torch::Tensor mean = torch::zeros({}, a.options());
    AT_DISPATCH_FLOATING_TYPES(a.scalar_type(), "ssim_forward", [&] {
        const scalar_t *__restrict__ pa = a.data_ptr<scalar_t>(), *__restrict__ pb = b.data_ptr<scalar_t>();
        scalar_t *ps = st.data_ptr<scalar_t>();
        for (int64_t i = 0; i < n; ++i) {
            ps[i] = pa[i], ps[n + i] = pb[i], ps[2 * n + i] = pa[i] * pa[i];
            ps[3 * n + i] = pb[i] * pb[i], ps[4 * n + i] = pa[i] * pb[i];
        }
        torch::Tensor bl = blur_separable(st, k, nthreads);
        const scalar_t *__restrict__ q = bl.data_ptr<scalar_t>();
        scalar_t *__restrict__ dmu = d.data_ptr<scalar_t>(), *__restrict__ daa = dmu + n, *__restrict__ dab = dmu + 2 * n;
        const scalar_t C1 = c1, C2 = c2, inv_n = scalar_t(1) / n;
        double total = 0;
        for (int64_t i = 0; i < n; ++i) {
            const scalar_t ma = q[i], mb = q[n + i];
            const scalar_t saa = q[2 * n + i] - ma * ma, sbb = q[3 * n + i] - mb * mb, sab = q[4 * n + i] - ma * mb;
            const scalar_t A1 = 2 * ma * mb + C1, A2 = 2 * sab + C2, B1 = ma * ma + mb * mb + C1, B2 = saa + sbb + C2;
            const scalar_t inv = scalar_t(1) / (B1 * B2), S = A1 * A2 * inv;
            total += S;
            const scalar_t dS_dsab = 2 * A1 * inv, dS_dsaa = -S / B2;
            // mu_a enters A1, B1 directly and sigma_aa, sigma_ab through -mu_a^2, -mu_a mu_b
            const scalar_t dS_dma = 2 * mb * A2 * inv - 2 * ma * S / B1 - mb * dS_dsab - 2 * ma * dS_dsaa;
            dmu[i] = dS_dma * inv_n, daa[i] = dS_dsaa * inv_n, dab[i] = dS_dsab * inv_n;
        }
        mean.fill_(total / n);
    });
    return {mean, d};
}

// d mean_ssim / d a = B(d_mu) + 2 a B(d_aa) + b B(d_ab), times the incoming gradient
torch::Tensor ssim_backward(torch::Tensor a, torch::Tensor b, torch::Tensor d, torch::Tensor k, double grad,
                            int64_t nthreads) {
    const int64_t n = a.numel();
    torch::Tensor bd = blur_separable(d.view({3 * a.size(0), a.size(1), a.size(2)}), k, nthreads);
    torch::Tensor ga = torch::empty_like(a);
    AT_DISPATCH_FLOATING_TYPES(a.scalar_type(), "ssim_backward", [&] {
        const scalar_t *__restrict__ pa = a.data_ptr<scalar_t>(), *__restrict__ pb = b.data_ptr<scalar_t>();
        const scalar_t *__restrict__ q = bd.data_ptr<scalar_t>();
        scalar_t *__restrict__ g = ga.data_ptr<scalar_t>();
        const scalar_t s = grad;
        for (int64_t i = 0; i < n; ++i) g[i] = s * (q[i] + 2 * pa[i] * q[n + i] + pb[i] * q[2 * n + i]);
    });
    return ga;
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
    m.def("ssim_forward", &ssim_forward, "mean SSIM and its window sensitivities");
    m.def("ssim_backward", &ssim_backward, "gradient of the mean SSIM w.r.t. the first image");
    m.def("blur_separable", &blur_separable, "separable same-size convolution (zero padding)");
    m.def("forward", &forward, "2DGS CPU rasteriser forward");
    m.def("backward", &backward, "2DGS CPU rasteriser backward");
}
