// Native CPU ray casting of the demo scene's textured quads: the nearest hit per pixel.
//
// The Python side (gsrealblur.capture.demo.render) makes the rays, the per-quad constants and each quad's pixel
// box, and fetches the textures; this file only intersects. It is the torch path of demo._nearest_hits operation
// for operation, in float32 and in the same order (built with -ffp-contract=off: no fused multiply-add), so both
// paths give the same bits:
//   proj_c = (d_0 a_0c + d_1 a_1c) + d_2 a_2c   (a = the columns n, e_u, e_v of the quad), denom = proj_0
//   t = num / (|denom| < 1e-9 ? 1e-9 : denom),  s_k = (at_uv_k + t proj_k) / norm_uv_k   (k = u, v)
//   a hit: 0 <= s_u, s_v <= 1 and t > 1e-4; the nearest hit wins, the lowest quad index on a tie.
// A pixel tries only the quads whose box (i0, i1, j0, j1; end exclusive; i0 < 0: no box) holds it. Rows are
// independent and run on torch.get_num_threads() worker threads (../../csrc/parallel.h, shared with
// gsrealblur.splat's compositing kernel), so the result does not depend on the thread count.
//
// Built as a plain torch operator library (TORCH_LIBRARY, loaded into torch.ops.gsrealblur_raycast) with ATen's own
// headers only, like the compositing kernel.

#include <ATen/Parallel.h>
#include <ATen/core/Tensor.h>
#include <ATen/ops/full.h>
#include <ATen/ops/zeros.h>
#include <torch/library.h>

#include "parallel.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace {


void check(const at::Tensor& t, const char* name, at::ScalarType type, int64_t dim) {
  TORCH_CHECK(t.device().is_cpu(), name, " must be a CPU tensor");
  TORCH_CHECK(t.scalar_type() == type, name, " has the wrong dtype");
  TORCH_CHECK(t.dim() == dim, name, " has the wrong number of dimensions");
  TORCH_CHECK(t.is_contiguous(), name, " must be contiguous");
}

}  // namespace

// dirs (H*W, 3) ray directions; axes (Q, 3, 3) with axes[q][r][c] the r-th coordinate of column c (n, e_u, e_v);
// num (Q,) (origin - eye) . n; at_uv (Q, 2) (eye - origin) . e_u, . e_v; norm_uv (Q, 2) |e_u|^2, |e_v|^2;
// boxes (Q, 4) int64 pixel boxes. Returns t (H*W,) (inf: no hit), quad (H*W,) int64 (-1: none), uv (H*W, 2).
std::vector<at::Tensor> nearest_hits(at::Tensor dirs, at::Tensor axes, at::Tensor num, at::Tensor at_uv,
                                     at::Tensor norm_uv, at::Tensor boxes, int64_t height, int64_t width) {
  check(dirs, "dirs", at::kFloat, 2);
  check(axes, "axes", at::kFloat, 3);
  check(num, "num", at::kFloat, 1);
  check(at_uv, "at_uv", at::kFloat, 2);
  check(norm_uv, "norm_uv", at::kFloat, 2);
  check(boxes, "boxes", at::kLong, 2);
  const int64_t Q = axes.size(0), N = height * width;
  TORCH_CHECK(dirs.size(0) == N && dirs.size(1) == 3, "dirs must be (height * width, 3)");
  TORCH_CHECK(num.size(0) == Q && at_uv.size(0) == Q && norm_uv.size(0) == Q && boxes.size(0) == Q && boxes.size(1) == 4,
              "one row per quad in num, at_uv, norm_uv and boxes");
  auto out_t = at::full({N}, std::numeric_limits<float>::infinity(), dirs.options());
  auto out_quad = at::full({N}, -1, dirs.options().dtype(at::kLong));
  auto out_uv = at::zeros({N, 2}, dirs.options());
  const float* d = dirs.data_ptr<float>();
  const float* a = axes.data_ptr<float>();
  const float* nm = num.data_ptr<float>();
  const float* auv = at_uv.data_ptr<float>();
  const float* nuv = norm_uv.data_ptr<float>();
  const int64_t* bx = boxes.data_ptr<int64_t>();
  float* ot = out_t.data_ptr<float>();
  int64_t* oq = out_quad.data_ptr<int64_t>();
  float* ouv = out_uv.data_ptr<float>();
  const float tiny = 1e-9f, near = 1e-4f;
  gsrealblur::parallel_items(height, [&](int64_t begin, int64_t end) {
    std::vector<int64_t> row_quads;  // the quads whose box holds row i, in index order
    row_quads.reserve(Q);
    for (int64_t i = begin; i < end; ++i) {
      row_quads.clear();
      for (int64_t q = 0; q < Q; ++q) {
        const int64_t* b = bx + 4 * q;
        if (b[0] >= 0 && i >= b[0] && i < b[1]) row_quads.push_back(q);
      }
      for (int64_t j = 0; j < width; ++j) {
        const int64_t p = i * width + j;
        const float d0 = d[3 * p], d1 = d[3 * p + 1], d2 = d[3 * p + 2];
        float best = std::numeric_limits<float>::infinity(), bu = 0.0f, bv = 0.0f;
        int64_t bq = -1;
        for (const int64_t q : row_quads) {
          const int64_t* b = bx + 4 * q;
          if (j < b[2] || j >= b[3]) continue;
          const float* m = a + 9 * q;  // m[3 r + c]
          float proj[3];
          for (int c = 0; c < 3; ++c) {
            float s = d0 * m[c];
            s = s + d1 * m[3 + c];
            proj[c] = s + d2 * m[6 + c];
          }
          const float denom = proj[0];
          const float t = nm[q] / (std::fabs(denom) < tiny ? tiny : denom);
          const float su = (auv[2 * q] + t * proj[1]) / nuv[2 * q];
          const float sv = (auv[2 * q + 1] + t * proj[2]) / nuv[2 * q + 1];
          if (su >= 0.0f && su <= 1.0f && sv >= 0.0f && sv <= 1.0f && t > near && t < best) {
            best = t, bq = q, bu = su, bv = sv;
          }
        }
        if (bq >= 0) {
          ot[p] = best, oq[p] = bq, ouv[2 * p] = bu, ouv[2 * p + 1] = bv;
        }
      }
    }
  });
  return {out_t, out_quad, out_uv};
}

// The namespace is gsrealblur.capture.demo's RAYCAST_EXTENSION: TORCH_LIBRARY pastes its argument as a token.
TORCH_LIBRARY(gsrealblur_raycast, m) {
  m.def("nearest_hits", &nearest_hits);  // nearest quad hit per pixel (CPU)
}
