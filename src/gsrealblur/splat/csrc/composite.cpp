// Native CPU front-to-back compositing of depth-sorted tile lists (3DGS semantics), forward and backward.
//
// The Python side (gsrealblur.splat.native) projects the Gaussians, builds the sorted tile lists and
// wraps these two functions in a torch.autograd.Function; this file only composites. Semantics match
// gsrealblur.splat.rasterize._composite exactly:
//   power = -0.5 (A dx^2 + C dy^2) - B dx dy,  dx = px - mx (pixel centres at j + 0.5, i + 0.5)
//   raw = o exp(power); a sample counts when power <= 0 and raw >= 1/255; alpha = min(raw, 0.99)
//   w_i = alpha_i T_i, T_i = prod_{k<i} (1 - alpha_k); compositing stops before T falls to <= 1e-4.
// Tiles are independent and run on torch.get_num_threads() worker threads (../../csrc/parallel.h: std::thread, tiles handed out
// one at a time; OpenMP pragmas would need the extension built against torch's own OpenMP runtime). The backward pass
// writes one gradient row per (tile, list entry) and sums them per Gaussian in a fixed order, so the
// result does not depend on the number of threads.
//
// Built as a plain torch operator library (TORCH_LIBRARY, loaded into torch.ops.gsrealblur_composite) with ATen's
// own headers only: <torch/extension.h> (pybind11 and the whole C++ API) took 31 of the build's 38 s on 2 cores.

#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/full.h>
#include <ATen/ops/ones.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include "parallel.h"

#include <algorithm>
#include <cmath>
#include <vector>

namespace {


constexpr double kAlphaMin = 1.0 / 255.0;
constexpr double kAlphaMax = 0.99;
constexpr double kTMin = 1e-4;

struct Geometry {
  int64_t cams, height, width, tile, tiles_x, tiles_y;
};

Geometry geometry(int64_t cams, int64_t height, int64_t width, int64_t tile) {
  return {cams, height, width, tile, (width + tile - 1) / tile, (height + tile - 1) / tile};
}

void check_inputs(const at::Tensor& means2d, const at::Tensor& conics, const at::Tensor& opacities,
                  const at::Tensor& colors, const at::Tensor& ids, const at::Tensor& starts,
                  const at::Tensor& counts) {
  for (const auto* t : {&means2d, &conics, &opacities, &colors, &ids, &starts, &counts}) {
    TORCH_CHECK(t->device().is_cpu(), "native composite runs on CPU tensors only");
    TORCH_CHECK(t->is_contiguous(), "native composite needs contiguous tensors");
  }
  TORCH_CHECK(means2d.dim() == 2 && means2d.size(1) == 2, "means2d must be (M, 2)");
  TORCH_CHECK(conics.dim() == 2 && conics.size(1) == 3, "conics must be (M, 3)");
  TORCH_CHECK(opacities.dim() == 1, "opacities must be (M,)");
  TORCH_CHECK(colors.dim() == 2, "colors must be (M, D)");
  TORCH_CHECK(ids.scalar_type() == at::kLong && starts.scalar_type() == at::kLong &&
                  counts.scalar_type() == at::kLong, "ids, starts and counts must be int64");
  TORCH_CHECK(means2d.scalar_type() == conics.scalar_type() && means2d.scalar_type() == opacities.scalar_type() &&
                  means2d.scalar_type() == colors.scalar_type(), "all float inputs must share one dtype");
}

// Per-tile copy of the list's Gaussians, contiguous for the pixel loops, with each Gaussian's pixel box
// inside the tile: the bounding box of the ellipse where o exp(power) >= 1/255, widened by a pixel
// (the per-pixel test inside the box is the exact one, so the box only skips samples that cannot count).
template <typename scalar_t>
struct TileList {
  std::vector<scalar_t> mx, my, a, b, c, o, col;
  std::vector<double> level;  // 2 ln(255 o): a sample counts only where A dx^2 + 2B dx dy + C dy^2 <= level
  std::vector<int32_t> bx0, bx1, by0, by1;  // inclusive-exclusive pixel ranges, tile-local
  void load(const scalar_t* m2d, const scalar_t* con, const scalar_t* op, const scalar_t* colors, const int64_t* ids,
            int64_t start, int64_t n, int64_t D, int64_t x0, int64_t y0, int64_t tw, int64_t th) {
    mx.resize(n); my.resize(n); a.resize(n); b.resize(n); c.resize(n); o.resize(n); col.resize(n * D);
    bx0.resize(n); bx1.resize(n); by0.resize(n); by1.resize(n); level.resize(n);
    for (int64_t k = 0; k < n; ++k) {
      const int64_t g = ids[start + k];
      mx[k] = m2d[2 * g]; my[k] = m2d[2 * g + 1];
      a[k] = con[3 * g]; b[k] = con[3 * g + 1]; c[k] = con[3 * g + 2];
      o[k] = op[g];
      for (int64_t d = 0; d < D; ++d) col[k * D + d] = colors[g * D + d];
      level[k] = 2.0 * std::log(std::max(255.0 * double(o[k]), 1.0));
      const double det = double(a[k]) * double(c[k]) - double(b[k]) * double(b[k]);
      if (!(o[k] * 255 >= 1) || !(det > 0)) {  // cannot reach 1/255 anywhere (or a degenerate conic)
        bx0[k] = bx1[k] = by0[k] = by1[k] = 0;
        continue;
      }
      const double rx = std::sqrt(level[k] * double(c[k]) / det), ry = std::sqrt(level[k] * double(a[k]) / det);
      // pixel j is inside when |j + 0.5 - mx| <= rx
      const double lx = std::floor(double(mx[k]) - rx - 0.5) - x0, hx = std::ceil(double(mx[k]) + rx - 0.5) - x0 + 1;
      const double ly = std::floor(double(my[k]) - ry - 0.5) - y0, hy = std::ceil(double(my[k]) + ry - 0.5) - y0 + 1;
      bx0[k] = int32_t(std::clamp(lx, 0.0, double(tw))); bx1[k] = int32_t(std::clamp(hx, 0.0, double(tw)));
      by0[k] = int32_t(std::clamp(ly, 0.0, double(th))); by1[k] = int32_t(std::clamp(hy, 0.0, double(th)));
    }
  }
};

template <typename scalar_t>
inline bool sample(const TileList<scalar_t>& L, int64_t k, scalar_t px, scalar_t py, scalar_t& power, scalar_t& raw) {
  const scalar_t dx = px - L.mx[k], dy = py - L.my[k];
  power = scalar_t(-0.5) * (L.a[k] * dx * dx + L.c[k] * dy * dy) - L.b[k] * dx * dy;
  if (power > 0) return false;
  raw = L.o[k] * std::exp(power);
  return raw >= scalar_t(kAlphaMin);
}

// Tile-local pixel columns [lo, hi) of row ly where Gaussian k can reach 1/255: the chord of its
// ellipse at that row's pixel centre, widened by a pixel against rounding.
template <typename scalar_t>
inline void row_span(const TileList<scalar_t>& L, int64_t k, int64_t x0, int64_t y0, int32_t ly, int32_t& lo, int32_t& hi) {
  const double dy = double(y0 + ly) + 0.5 - double(L.my[k]);
  const double A = L.a[k], Bc = L.b[k], C = L.c[k];
  const double disc = Bc * Bc * dy * dy - A * (C * dy * dy - L.level[k]);
  if (disc < 0) {
    lo = hi = 0;
    return;
  }
  const double root = std::sqrt(disc), centre = double(L.mx[k]) - Bc * dy / A - 0.5 - double(x0);
  lo = std::max(L.bx0[k], int32_t(std::max(std::floor(centre - root / A), -1.0)));
  hi = std::min(L.bx1[k], int32_t(std::max(std::ceil(centre + root / A) + 1, 0.0)));
}

struct TileBox {
  int64_t cam, x0, y0, tw, th;  // tile origin and its width/height inside the image
};

inline TileBox tile_box(const Geometry& G, int64_t t) {
  const int64_t cam = t / (G.tiles_x * G.tiles_y), tin = t % (G.tiles_x * G.tiles_y);
  const int64_t x0 = (tin % G.tiles_x) * G.tile, y0 = (tin / G.tiles_x) * G.tile;
  return {cam, x0, y0, std::min(G.tile, G.width - x0), std::min(G.tile, G.height - y0)};
}

// The sorted tile lists and per-Gaussian arrays both passes read.
template <typename scalar_t>
struct ListInputs {
  const scalar_t *m2d, *con, *op, *cl;
  const int64_t *id, *st, *ct;
  int64_t D;
  ListInputs(const at::Tensor& means2d, const at::Tensor& conics, const at::Tensor& opacities, const at::Tensor& colors,
             const at::Tensor& ids, const at::Tensor& starts, const at::Tensor& counts)
      : m2d(means2d.data_ptr<scalar_t>()), con(conics.data_ptr<scalar_t>()), op(opacities.data_ptr<scalar_t>()),
        cl(colors.data_ptr<scalar_t>()), id(ids.data_ptr<int64_t>()), st(starts.data_ptr<int64_t>()),
        ct(counts.data_ptr<int64_t>()), D(colors.size(1)) {}
  void load(TileList<scalar_t>& L, int64_t t, const TileBox& B) const {
    L.load(m2d, con, op, cl, id, st[t], ct[t], D, B.x0, B.y0, B.tw, B.th);
  }
};

// Call body(p, px, py, power, raw) for every pixel of Gaussian k's footprint in tile B where the sample
// counts (power <= 0, alpha >= 1/255), except pixels for which skip(p) is true; p is tile-local.
template <typename scalar_t, typename Skip, typename Body>
inline void for_each_sample(const TileList<scalar_t>& L, int64_t k, const TileBox& B, Skip&& skip, Body&& body) {
  for (int32_t ly = L.by0[k]; ly < L.by1[k]; ++ly) {
    const scalar_t py = scalar_t(B.y0 + ly) + scalar_t(0.5);
    int32_t lo, hi;
    row_span(L, k, B.x0, B.y0, ly, lo, hi);
    for (int32_t lx = lo; lx < hi; ++lx) {
      const int64_t p = ly * B.tw + lx;
      if (skip(p)) continue;
      const scalar_t px = scalar_t(B.x0 + lx) + scalar_t(0.5);
      scalar_t power, raw;
      if (!sample(L, k, px, py, power, raw)) continue;
      body(p, px, py, power, raw);
    }
  }
}

// The loops run Gaussian by Gaussian in depth order over each Gaussian's box, keeping per-pixel
// transmittance: the same per-pixel front-to-back sequence as the reference, without visiting the
// (pixel, Gaussian) pairs that are too far apart to count.
template <typename scalar_t>
void forward_impl(const Geometry& G, const at::Tensor& means2d, const at::Tensor& conics,
                  const at::Tensor& opacities, const at::Tensor& colors, const at::Tensor& ids,
                  const at::Tensor& starts, const at::Tensor& counts, at::Tensor& out_color,
                  at::Tensor& out_alpha, at::Tensor& out_T, at::Tensor& out_last) {
  const ListInputs<scalar_t> in(means2d, conics, opacities, colors, ids, starts, counts);
  const int64_t D = in.D;
  scalar_t* oc = out_color.data_ptr<scalar_t>();
  scalar_t* oa = out_alpha.data_ptr<scalar_t>();
  scalar_t* oT = out_T.data_ptr<scalar_t>();
  int32_t* ol = out_last.data_ptr<int32_t>();
  const int64_t n_tiles = G.cams * G.tiles_x * G.tiles_y;
  gsrealblur::parallel_items(n_tiles, [&](int64_t begin, int64_t end) {
    TileList<scalar_t> L;
    std::vector<scalar_t> T, acc;
    std::vector<char> done;
    std::vector<int32_t> last;
    for (int64_t t = begin; t < end; ++t) {
      const int64_t n = in.ct[t];
      if (n == 0) continue;
      const TileBox B = tile_box(G, t);
      in.load(L, t, B);
      const int64_t P = B.tw * B.th;
      T.assign(P, scalar_t(1));
      acc.assign(P * D, scalar_t(0));
      done.assign(P, 0);
      last.assign(P, -1);
      int64_t active = P;
      for (int64_t k = 0; k < n && active > 0; ++k) {
        for_each_sample(L, k, B, [&](int64_t p) { return done[p] != 0; },
                        [&](int64_t p, scalar_t, scalar_t, scalar_t, scalar_t raw) {
          const scalar_t alpha = std::min(raw, scalar_t(kAlphaMax));
          const scalar_t next_T = T[p] * (1 - alpha);
          if (next_T <= scalar_t(kTMin)) {
            done[p] = 1;
            --active;
            return;
          }
          const scalar_t w = alpha * T[p];
          for (int64_t d = 0; d < D; ++d) acc[p * D + d] += w * L.col[k * D + d];
          T[p] = next_T;
          last[p] = int32_t(k);
        });
      }
      for (int64_t ly = 0; ly < B.th; ++ly) {
        for (int64_t lx = 0; lx < B.tw; ++lx) {
          const int64_t p = ly * B.tw + lx, pix = (B.cam * G.height + B.y0 + ly) * G.width + B.x0 + lx;
          for (int64_t d = 0; d < D; ++d) oc[pix * D + d] = acc[p * D + d];
          oa[pix] = 1 - T[p];
          oT[pix] = T[p];
          ol[pix] = last[p];
        }
      }
    }
  });
}

template <typename scalar_t>
void backward_impl(const Geometry& G, const at::Tensor& means2d, const at::Tensor& conics,
                   const at::Tensor& opacities, const at::Tensor& colors, const at::Tensor& ids,
                   const at::Tensor& starts, const at::Tensor& counts, const at::Tensor& final_T,
                   const at::Tensor& last_index, const at::Tensor& grad_color, const at::Tensor& grad_alpha,
                   at::Tensor& rows) {
  // One back-to-front pass per tile from each pixel's final transmittance and last contributor (saved by
  // the forward pass): T_i = T_{i+1} / (1 - alpha_i), and with g_k = dL/dw_k = gC . c_k + gA,
  // dL/dalpha_i = g_i T_i - (sum_{k>i} g_k w_k) / (1 - alpha_i), chained to the parameters.
  // rows: (n_intersections, 6 + D) = d/d[mx, my, A, B, C, o, color...] for each (tile, list entry).
  const ListInputs<scalar_t> in(means2d, conics, opacities, colors, ids, starts, counts);
  const int64_t D = in.D, R = 6 + D;
  const scalar_t* fT = final_T.data_ptr<scalar_t>();
  const int32_t* fl = last_index.data_ptr<int32_t>();
  const scalar_t* gc = grad_color.data_ptr<scalar_t>();
  const scalar_t* ga = grad_alpha.data_ptr<scalar_t>();
  scalar_t* out = rows.data_ptr<scalar_t>();
  const int64_t n_tiles = G.cams * G.tiles_x * G.tiles_y;
  gsrealblur::parallel_items(n_tiles, [&](int64_t begin, int64_t end) {
    TileList<scalar_t> L;
    std::vector<scalar_t> T, later, gcol, galpha;
    std::vector<int32_t> last;
    std::vector<scalar_t> r(R);
    for (int64_t t = begin; t < end; ++t) {
      if (in.ct[t] == 0) continue;
      const TileBox B = tile_box(G, t);
      in.load(L, t, B);
      const int64_t P = B.tw * B.th;
      gcol.resize(P * D);
      galpha.resize(P);
      T.resize(P);
      last.resize(P);
      later.assign(P, scalar_t(0));
      int32_t deepest = -1;
      for (int64_t ly = 0; ly < B.th; ++ly) {
        for (int64_t lx = 0; lx < B.tw; ++lx) {
          const int64_t p = ly * B.tw + lx, pix = (B.cam * G.height + B.y0 + ly) * G.width + B.x0 + lx;
          for (int64_t d = 0; d < D; ++d) gcol[p * D + d] = gc[pix * D + d];
          galpha[p] = ga[pix];
          T[p] = fT[pix];
          last[p] = fl[pix];
          deepest = std::max(deepest, last[p]);
        }
      }
      scalar_t* tile_rows = out + in.st[t] * R;
      for (int64_t k = deepest; k >= 0; --k) {
        std::fill(r.begin(), r.end(), scalar_t(0));
        bool touched = false;
        for_each_sample(L, k, B, [&](int64_t p) { return k > last[p]; },
                        [&](int64_t p, scalar_t px, scalar_t py, scalar_t, scalar_t raw) {
          touched = true;
          const scalar_t alpha = std::min(raw, scalar_t(kAlphaMax));
          const scalar_t one_minus = 1 - alpha;
          const scalar_t Tk = T[p] / one_minus;
          const scalar_t w = alpha * Tk;
          scalar_t g = galpha[p];
          for (int64_t d = 0; d < D; ++d) {
            g += gcol[p * D + d] * L.col[k * D + d];
            r[6 + d] += w * gcol[p * D + d];
          }
          if (raw < scalar_t(kAlphaMax)) {
            const scalar_t g_alpha = g * Tk - later[p] / one_minus;
            const scalar_t g_power = g_alpha * raw;
            const scalar_t dx = px - L.mx[k], dy = py - L.my[k];
            r[0] += g_power * (L.a[k] * dx + L.b[k] * dy);
            r[1] += g_power * (L.c[k] * dy + L.b[k] * dx);
            r[2] += g_power * scalar_t(-0.5) * dx * dx;
            r[3] += g_power * (-dx * dy);
            r[4] += g_power * scalar_t(-0.5) * dy * dy;
            r[5] += g_alpha * raw / L.o[k];
          }
          later[p] += g * w;
          T[p] = Tk;
        });
        if (touched) std::copy(r.begin(), r.end(), tile_rows + k * R);
      }
    }
  });
}

}  // namespace

std::vector<at::Tensor> composite_forward(at::Tensor means2d, at::Tensor conics, at::Tensor opacities,
                                             at::Tensor colors, at::Tensor ids, at::Tensor starts,
                                             at::Tensor counts, int64_t cams, int64_t height, int64_t width,
                                             int64_t tile) {
  check_inputs(means2d, conics, opacities, colors, ids, starts, counts);
  const Geometry G = geometry(cams, height, width, tile);
  TORCH_CHECK(counts.numel() == G.cams * G.tiles_x * G.tiles_y, "counts must have one entry per tile");
  auto out_color = at::zeros({cams, height, width, colors.size(1)}, colors.options());
  auto out_alpha = at::zeros({cams, height, width}, colors.options());
  auto out_T = at::ones({cams, height, width}, colors.options());
  auto out_last = at::full({cams, height, width}, -1, colors.options().dtype(at::kInt));
  AT_DISPATCH_FLOATING_TYPES(colors.scalar_type(), "composite_forward", [&] {
    forward_impl<scalar_t>(G, means2d, conics, opacities, colors, ids, starts, counts, out_color, out_alpha, out_T, out_last);
  });
  return {out_color, out_alpha, out_T, out_last};
}

std::vector<at::Tensor> composite_backward(at::Tensor means2d, at::Tensor conics, at::Tensor opacities,
                                              at::Tensor colors, at::Tensor ids, at::Tensor starts,
                                              at::Tensor counts, int64_t cams, int64_t height, int64_t width,
                                              int64_t tile, at::Tensor final_T, at::Tensor last_index,
                                              at::Tensor grad_color, at::Tensor grad_alpha) {
  check_inputs(means2d, conics, opacities, colors, ids, starts, counts);
  const Geometry G = geometry(cams, height, width, tile);
  grad_color = grad_color.contiguous();
  grad_alpha = grad_alpha.contiguous();
  const int64_t M = means2d.size(0), D = colors.size(1), R = 6 + D;
  auto rows = at::zeros({ids.numel(), R}, colors.options());
  AT_DISPATCH_FLOATING_TYPES(colors.scalar_type(), "composite_backward", [&] {
    backward_impl<scalar_t>(G, means2d, conics, opacities, colors, ids, starts, counts, final_T.contiguous(),
                            last_index.contiguous(), grad_color, grad_alpha, rows);
  });
  // Sum the rows per Gaussian in list order (sequential: deterministic whatever the thread count).
  auto per_gauss = at::zeros({M, R}, colors.options());
  AT_DISPATCH_FLOATING_TYPES(colors.scalar_type(), "composite_reduce", [&] {
    const scalar_t* r = rows.data_ptr<scalar_t>();
    const int64_t* id = ids.data_ptr<int64_t>();
    scalar_t* g = per_gauss.data_ptr<scalar_t>();
    for (int64_t i = 0; i < ids.numel(); ++i) {
      scalar_t* dst = g + id[i] * R;
      const scalar_t* src = r + i * R;
      for (int64_t j = 0; j < R; ++j) dst[j] += src[j];
    }
  });
  return {per_gauss.narrow(1, 0, 2), per_gauss.narrow(1, 2, 3), per_gauss.select(1, 5), per_gauss.narrow(1, 6, D)};
}

// The namespace is gsrealblur.splat.native.EXTENSION_NAME: TORCH_LIBRARY pastes its argument as a token, so the
// build's TORCH_EXTENSION_NAME macro cannot stand in for it.
TORCH_LIBRARY(gsrealblur_composite, m) {
  m.def("forward", &composite_forward);    // composite sorted tile lists (CPU)
  m.def("backward", &composite_backward);  // gradients of forward (CPU)
}
