"""Gaussian rasterization with gsplat's call signature: a pure-PyTorch tile renderer (CPU or any device)
and gsplat itself on CUDA.

Conventions (gsplat's): ``viewmats`` are world-to-camera 4x4 (OpenCV axes), ``Ks`` pinhole intrinsics with
pixel centres at (j + 0.5, i + 0.5), quaternions wxyz, ``scales`` linear (not log), ``opacities`` in
[0, 1] (not logits). Colours are whatever the caller composites (linear in, linear out); with
``sh_degree`` set, ``colors`` are SH coefficients (N, K, 3) and the rendered colour is
``max(SH(dir) + 0.5, 0)``.

The torch backend follows 3DGS semantics exactly: EWA projection with the 0.3 px low-pass (``eps2d``),
per-pixel alpha ``min(0.99, o * exp(-0.5 d^T conic d))``, samples with alpha < 1/255 skipped, front-to-back
compositing that stops before transmittance falls to 1e-4. It is differentiable with respect to every
Gaussian parameter and the viewmats (autograd). Memory stays bounded: tile-Gaussian lists are sorted
once, tiles are bucketed by list length and composited in chunks of at most ``chunk_elements``
(pixel x list-entry) elements, each chunk recomputed in the backward pass instead of being stored.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch.utils.checkpoint import checkpoint

from .native import NativeComposite, native_available
from .sh import eval_sh

ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
T_MIN = 1e-4


def quat_to_rotmat(quats: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (N, 3, 3) from wxyz quaternions (normalised here)."""
    q = quats / quats.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(-1, 3, 3)


def quat_scale_to_covar(quats: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """3D covariances (N, 3, 3) = R diag(s)^2 R^T from wxyz quaternions (normalised here) and scales."""
    m = quat_to_rotmat(quats) * scales[:, None, :]
    return m @ m.transpose(-1, -2)


def project_gaussians(means, covars, viewmats, Ks, width, height, eps2d, near_plane, far_plane):
    """EWA projection. Returns means2d (C,N,2), cov2d (C,N,2,2) with the low-pass added, its unfiltered
    determinant, depths (C,N) and a validity mask (C,N)."""
    rot = viewmats[:, :3, :3]
    trans = viewmats[:, :3, 3]
    mc = torch.einsum("cij,nj->cni", rot, means) + trans[:, None, :]
    covc = torch.einsum("cij,njk,clk->cnil", rot, covars, rot)
    tx, ty, tz = mc.unbind(-1)
    fx, fy = Ks[:, 0, 0][:, None], Ks[:, 1, 1][:, None]
    cx, cy = Ks[:, 0, 2][:, None], Ks[:, 1, 2][:, None]
    valid = (tz > near_plane) & (tz < far_plane)
    tz_safe = torch.where(valid, tz, torch.ones_like(tz))
    tan_fovx, tan_fovy = 0.5 * width / fx, 0.5 * height / fy
    lim_x_pos, lim_x_neg = (width - cx) / fx + 0.3 * tan_fovx, cx / fx + 0.3 * tan_fovx
    lim_y_pos, lim_y_neg = (height - cy) / fy + 0.3 * tan_fovy, cy / fy + 0.3 * tan_fovy
    x_cl = tz_safe * torch.minimum(torch.maximum(tx / tz_safe, -lim_x_neg), lim_x_pos)
    y_cl = tz_safe * torch.minimum(torch.maximum(ty / tz_safe, -lim_y_neg), lim_y_pos)
    zero = torch.zeros_like(tz)
    jac = torch.stack(
        [fx / tz_safe + zero, zero, -fx * x_cl / tz_safe**2, zero, fy / tz_safe + zero, -fy * y_cl / tz_safe**2], dim=-1
    ).reshape(*tz.shape, 2, 3)
    cov2d = jac @ covc @ jac.transpose(-1, -2)
    det_raw = cov2d[..., 0, 0] * cov2d[..., 1, 1] - cov2d[..., 0, 1] * cov2d[..., 1, 0]
    cov2d = cov2d + eps2d * torch.eye(2, dtype=cov2d.dtype, device=cov2d.device)
    means2d = torch.stack([fx * tx / tz_safe + cx, fy * ty / tz_safe + cy], dim=-1)
    return means2d, cov2d, det_raw, tz, valid


def _composite(pix, m2d, conic, opac, color):
    """Front-to-back compositing of one chunk of tiles, written as plain autograd ops (the reference).

    pix (P, 2) pixel centres relative to each tile's origin; per tile list (G, L): m2d (G, L, 2) means
    relative to the tile origin, conic (G, L, 3), opac (G, L), color (G, L, D).
    Returns colour (G, P, D) and accumulated alpha (G, P).
    """
    dx = pix[None, :, None, 0] - m2d[:, None, :, 0]
    dy = pix[None, :, None, 1] - m2d[:, None, :, 1]
    a, b, c = conic[:, None, :, 0], conic[:, None, :, 1], conic[:, None, :, 2]
    power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
    alpha = torch.clamp_max(opac[:, None, :] * torch.exp(power), ALPHA_MAX)
    alpha = torch.where((power <= 0) & (alpha >= ALPHA_MIN), alpha, torch.zeros_like(alpha))
    trans_incl = torch.cumprod(1.0 - alpha, dim=-1)
    trans_excl = torch.cat([torch.ones_like(trans_incl[..., :1]), trans_incl[..., :-1]], dim=-1)
    weights = alpha * trans_excl * (trans_incl > T_MIN)
    return torch.bmm(weights, color), weights.sum(-1)


def _pixel_basis(pix: torch.Tensor) -> torch.Tensor:
    """(P, 6) monomials [1, x, y, x^2, y^2, xy] of tile-local pixel centres."""
    x, y = pix[:, 0], pix[:, 1]
    return torch.stack([torch.ones_like(x), x, y, x * x, y * y, x * y], dim=-1)


def _power_coeffs(m2d, conic):
    """Coefficients (G, 6, L) with power(p) = basis(p) . coeffs: the Gaussian exponent as a quadratic in
    tile-local pixel coordinates, so that all (pixel, Gaussian) exponents of a tile come from one matmul."""
    mx, my = m2d[..., 0], m2d[..., 1]
    a, b, c = conic[..., 0], conic[..., 1], conic[..., 2]
    return torch.stack(
        [-0.5 * a * mx * mx - 0.5 * c * my * my - b * mx * my, a * mx + b * my, c * my + b * mx, -0.5 * a, -0.5 * c, -b], dim=1
    )


def _fused_forward(basis, m2d, conic, opac, color):
    power = torch.matmul(basis, _power_coeffs(m2d, conic))  # (G, P, L)
    raw = opac[:, None, :] * torch.exp(power)
    valid = (power <= 0) & (raw >= ALPHA_MIN)
    alpha = torch.where(valid, raw.clamp_max(ALPHA_MAX), torch.zeros_like(raw))
    trans_incl = torch.cumprod(1.0 - alpha, dim=-1)
    trans_excl = torch.cat([torch.ones_like(trans_incl[..., :1]), trans_incl[..., :-1]], dim=-1)
    keep = trans_incl > T_MIN
    weights = alpha * trans_excl * keep
    return raw, valid, alpha, trans_excl, keep, weights


class _FusedComposite(torch.autograd.Function):
    """Same result as :func:`_composite` with a hand-written backward that recomputes the chunk's alphas
    instead of storing them (memory per chunk only) and reduces over pixels with one matmul."""

    @staticmethod
    def forward(ctx, basis, m2d, conic, opac, color):
        *_, weights = _fused_forward(basis, m2d, conic, opac, color)
        ctx.save_for_backward(basis, m2d, conic, opac, color)
        return torch.bmm(weights, color), weights.sum(-1)

    @staticmethod
    def backward(ctx, grad_color_out, grad_alpha_out):
        basis, m2d, conic, opac, color = ctx.saved_tensors
        raw, valid, alpha, trans_excl, keep, weights = _fused_forward(basis, m2d, conic, opac, color)
        grad_color = torch.bmm(weights.transpose(1, 2), grad_color_out)
        g_w = torch.bmm(grad_color_out, color.transpose(1, 2)) + grad_alpha_out[..., None]
        gw = g_w * weights
        later = gw.sum(-1, keepdim=True) - torch.cumsum(gw, dim=-1)  # sum over k > i of g_k w_k
        g_alpha = g_w * trans_excl * keep - later / (1.0 - alpha)
        g_power = torch.where(valid & (raw < ALPHA_MAX), g_alpha * raw, torch.zeros_like(raw))
        moments = torch.matmul(basis.transpose(0, 1), g_power)  # (G, 6, L)
        m0, m1, m2, m3, m4, m5 = moments.unbind(1)
        mx, my = m2d[..., 0], m2d[..., 1]
        a, b, c = conic[..., 0], conic[..., 1], conic[..., 2]
        g_a = -0.5 * mx * mx * m0 + mx * m1 - 0.5 * m3
        g_c = -0.5 * my * my * m0 + my * m2 - 0.5 * m4
        g_b = -mx * my * m0 + my * m1 + mx * m2 - m5
        g_mx = (-a * mx - b * my) * m0 + a * m1 + b * m2
        g_my = (-c * my - b * mx) * m0 + b * m1 + c * m2
        g_opac = torch.where(opac > 0, m0 / opac.clamp(min=1e-30), torch.zeros_like(opac))
        return None, torch.stack([g_mx, g_my], -1), torch.stack([g_a, g_b, g_c], -1), g_opac, grad_color


def _tile_lists(means2d, radii, depths, tile_size, tiles_x, tiles_y):
    """Sorted (tile, gaussian) intersections. Returns flat gaussian ids sorted by (tile, depth) and
    per-tile counts (C * tiles_y * tiles_x,). Gaussian ids index the flattened (C * N) arrays."""
    C, N = depths.shape
    dev = depths.device
    mx, my = means2d[..., 0].reshape(-1), means2d[..., 1].reshape(-1)
    rx, ry = radii[..., 0].reshape(-1).to(mx.dtype), radii[..., 1].reshape(-1).to(mx.dtype)
    vis = (rx > 0) & (ry > 0)
    x0 = torch.clamp(torch.floor((mx - rx) / tile_size), 0, tiles_x).long()
    x1 = torch.clamp(torch.ceil((mx + rx) / tile_size), 0, tiles_x).long()
    y0 = torch.clamp(torch.floor((my - ry) / tile_size), 0, tiles_y).long()
    y1 = torch.clamp(torch.ceil((my + ry) / tile_size), 0, tiles_y).long()
    wx, wy = (x1 - x0).clamp(min=0), (y1 - y0).clamp(min=0)
    counts = torch.where(vis, wx * wy, torch.zeros_like(wx))
    tiles_per_gauss = counts.reshape(C, N)
    total = int(counts.sum())
    n_tiles = C * tiles_x * tiles_y
    if total == 0:
        return torch.zeros(0, dtype=torch.long, device=dev), torch.zeros(n_tiles, dtype=torch.long, device=dev), tiles_per_gauss
    gid = torch.repeat_interleave(torch.arange(C * N, device=dev), counts)
    start = torch.cumsum(counts, 0) - counts
    local = torch.arange(total, device=dev) - torch.repeat_interleave(start, counts)
    w_rep = wx[gid]
    tx = x0[gid] + local % w_rep
    ty = y0[gid] + local // w_rep
    cam = gid // N
    tile = (cam * tiles_y + ty) * tiles_x + tx
    rank = torch.empty(C * N, dtype=torch.long, device=dev)
    order = torch.argsort(depths.reshape(C, N), dim=1, stable=True)
    rank.view(C, N).scatter_(1, order, torch.arange(N, device=dev).expand(C, N).contiguous())
    key = tile * N + rank[gid]
    key, perm = torch.sort(key, stable=True)
    return gid[perm], torch.bincount(tile, minlength=n_tiles), tiles_per_gauss


def _extent(opac: torch.Tensor, a: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Half-widths (x, y) in pixels of the box where a splat's alpha drops below 1/255: sqrt(2 ln(255 o))
    standard deviations per axis of the 2D covariance with diagonal (a, c)."""
    sigmas = torch.sqrt(2.0 * torch.log(torch.clamp(opac * 255.0, min=1.0)))
    return torch.ceil(sigmas * torch.sqrt(torch.clamp(a, min=0))), torch.ceil(sigmas * torch.sqrt(torch.clamp(c, min=0)))


def _box_overlaps(means2d, rx, ry, x0: float, y0: float, x1: float, y1: float) -> torch.Tensor:
    return (means2d[..., 0] + rx > x0) & (means2d[..., 0] - rx < x1) & (means2d[..., 1] + ry > y0) & (means2d[..., 1] - ry < y1)


def visible_mask(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor, opacities: torch.Tensor, viewmat: torch.Tensor,
                 K: torch.Tensor, width: int, height: int, margin: float = 0.0, near_plane: float = 0.01, far_plane: float = 1e10,
                 eps2d: float = 0.3, rasterize_mode: str = "classic") -> torch.Tensor:
    """(N,) bool: the Gaussians whose splat (the projected footprint this module's renderer draws: EWA
    projection, alpha above 1/255) overlaps the image of one camera enlarged by ``margin`` x its width and
    height on each side. With ``margin = 0`` rendering only these gives the same image as rendering all
    (the others touch no pixel); a margin keeps that true for poses near ``viewmat``. A Gaussian whose
    centre lies outside the view but whose splat reaches into it (a large one near the camera) is kept.
    ``viewmat`` (4, 4) world-to-camera, ``K`` (3, 3)."""
    with torch.no_grad():
        covars = quat_scale_to_covar(quats, scales)
        means2d, cov2d, det_raw, _, valid = project_gaussians(means, covars, viewmat[None], K[None], width, height, eps2d, near_plane, far_plane)
        a, b, c = cov2d[0, :, 0, 0], cov2d[0, :, 0, 1], cov2d[0, :, 1, 1]
        det = a * c - b * b
        opac = opacities
        if rasterize_mode == "antialiased":
            opac = opac * torch.sqrt(torch.clamp(det_raw[0] / torch.where(det > 0, det, torch.ones_like(det)), min=0.0))
        rx, ry = _extent(opac, a, c)
        mw, mh = margin * width, margin * height
        return valid[0] & (det > 0) & _box_overlaps(means2d[0], rx, ry, -mw, -mh, width + mw, height + mh)


def _rasterize_torch(means, quats, scales, opacities, colors, viewmats, Ks, width, height, near_plane, far_plane,
                     eps2d, sh_degree, backgrounds, render_mode, rasterize_mode, tile_size, chunk_elements, composite):
    C, N = viewmats.shape[0], means.shape[0]
    device = means.device
    covars = quat_scale_to_covar(quats, scales)
    means2d, cov2d, det_raw, depths, valid = project_gaussians(means, covars, viewmats, Ks, width, height, eps2d, near_plane, far_plane)
    a, b, c = cov2d[..., 0, 0], cov2d[..., 0, 1], cov2d[..., 1, 1]
    det = a * c - b * b
    valid = valid & (det > 0)
    det_safe = torch.where(valid, det, torch.ones_like(det))
    conics = torch.stack([c / det_safe, -b / det_safe, a / det_safe], dim=-1)
    opac = opacities[None, :].expand(C, N)
    if rasterize_mode == "antialiased":
        opac = opac * torch.sqrt(torch.clamp(det_raw / det_safe, min=0.0))
    with torch.no_grad():
        rx, ry = _extent(opac, a, c)
        inside = valid & _box_overlaps(means2d, rx, ry, 0.0, 0.0, width, height)
        radii = torch.stack([rx, ry], dim=-1).where(inside[..., None], torch.zeros_like(means2d)).to(torch.int32)

    # colours per camera
    if sh_degree is not None:
        centres = -torch.einsum("cji,cj->ci", viewmats[:, :3, :3], viewmats[:, :3, 3])  # -R^T t
        dirs = means[None, :, :] - centres[:, None, :]
        k = (sh_degree + 1) ** 2
        col = torch.clamp_min(eval_sh(sh_degree, colors[None, :, :k, :].expand(C, -1, -1, -1), dirs) + 0.5, 0.0)
    else:
        col = colors[None].expand(C, *colors.shape) if colors.dim() == 2 else colors
    if render_mode in ("RGB+ED", "RGB+D"):
        col = torch.cat([col, depths[..., None]], dim=-1)
    elif render_mode in ("ED", "D"):
        col = depths[..., None]
    D = col.shape[-1]

    tiles_x, tiles_y = math.ceil(width / tile_size), math.ceil(height / tile_size)
    n_tiles = C * tiles_x * tiles_y
    flat_ids, tile_counts, tiles_per_gauss = _tile_lists(means2d.detach(), radii, depths.detach(), tile_size, tiles_x, tiles_y)

    if composite == "native":
        starts = torch.cumsum(tile_counts, 0) - tile_counts
        color_img, alpha_img = NativeComposite.apply(
            means2d.reshape(C * N, 2), conics.reshape(C * N, 3), (opac * valid).reshape(C * N), col.reshape(C * N, D),
            flat_ids.contiguous(), starts.contiguous(), tile_counts.contiguous(), C, height, width, tile_size,
        )
        return _finish(color_img, alpha_img[..., None], backgrounds, render_mode, means2d, radii, depths, conics, opac,
                       tiles_per_gauss, width, height, C, tile_size, tile_counts, tiles_x, tiles_y)

    # Flattened per-Gaussian data with one inert entry (opacity 0) at index C*N for padding.
    def with_dummy(x):
        return torch.cat([x.reshape(C * N, *x.shape[2:]), torch.zeros(1, *x.shape[2:], dtype=x.dtype, device=device)], 0)

    m2d_f, conic_f, opac_f, col_f = with_dummy(means2d), with_dummy(conics), with_dummy(opac * valid), with_dummy(col)
    starts = torch.cumsum(tile_counts, 0) - tile_counts
    P = tile_size * tile_size
    ly, lx = torch.meshgrid(torch.arange(tile_size, device=device), torch.arange(tile_size, device=device), indexing="ij")
    local_pix = torch.stack([lx.reshape(-1), ly.reshape(-1)], -1).to(means.dtype) + 0.5
    basis = _pixel_basis(local_pix)

    order = torch.argsort(tile_counts, descending=True, stable=True)
    busy = order[tile_counts[order] > 0]
    out_tiles, out_color, out_alpha = [], [], []
    need_grad = torch.is_grad_enabled() and any(t.requires_grad for t in (means, quats, scales, opacities, colors, viewmats))
    i = 0
    while i < len(busy):
        lmax = int(tile_counts[busy[i]])
        g = max(1, min(len(busy) - i, chunk_elements // (P * lmax)))
        tiles = busy[i : i + g]
        i += g
        ar = torch.arange(lmax, device=device)
        cnt = tile_counts[tiles]
        pos = starts[tiles][:, None] + ar[None, :]
        take = ar[None, :] < cnt[:, None]
        idx = torch.where(take, flat_ids[pos.clamp(max=max(len(flat_ids) - 1, 0))], torch.full_like(pos, C * N))
        t_in_cam = tiles % (tiles_x * tiles_y)
        origin = torch.stack([(t_in_cam % tiles_x) * tile_size, (t_in_cam // tiles_x) * tile_size], -1).to(means.dtype)
        m2d_local = m2d_f[idx] - origin[:, None, :]  # tile-local coordinates keep the quadratic exact in float32
        if composite == "fused":
            color_t, alpha_t = _FusedComposite.apply(basis, m2d_local, conic_f[idx], opac_f[idx], col_f[idx])
        elif need_grad:
            color_t, alpha_t = checkpoint(_composite, local_pix, m2d_local, conic_f[idx], opac_f[idx], col_f[idx], use_reentrant=False)
        else:
            color_t, alpha_t = _composite(local_pix, m2d_local, conic_f[idx], opac_f[idx], col_f[idx])
        out_tiles.append(tiles)
        out_color.append(color_t)
        out_alpha.append(alpha_t)

    canvas_c = torch.zeros(n_tiles, P, D, dtype=means.dtype, device=device)
    canvas_a = torch.zeros(n_tiles, P, dtype=means.dtype, device=device)
    if out_tiles:
        tiles_all = torch.cat(out_tiles)
        canvas_c = canvas_c.index_copy(0, tiles_all, torch.cat(out_color))
        canvas_a = canvas_a.index_copy(0, tiles_all, torch.cat(out_alpha))

    def to_image(x):
        x = x.reshape(C, tiles_y, tiles_x, tile_size, tile_size, -1).permute(0, 1, 3, 2, 4, 5)
        return x.reshape(C, tiles_y * tile_size, tiles_x * tile_size, -1)[:, :height, :width]

    return _finish(to_image(canvas_c), to_image(canvas_a[..., None]), backgrounds, render_mode, means2d, radii, depths,
                   conics, opac, tiles_per_gauss, width, height, C, tile_size, tile_counts, tiles_x, tiles_y)


def _finish(render_colors, render_alphas, backgrounds, render_mode, means2d, radii, depths, conics, opac,
            tiles_per_gauss, width, height, C, tile_size, tile_counts, tiles_x, tiles_y):
    """Expected depth, background and the meta dict shared by every composite."""
    if render_mode in ("RGB+ED", "ED"):
        depth = render_colors[..., -1:] / render_alphas.clamp(min=1e-10)
        render_colors = torch.cat([render_colors[..., :-1], depth], dim=-1)
    if backgrounds is not None:
        bg = backgrounds.reshape(C, 1, 1, -1)
        if render_mode in ("RGB+ED", "RGB+D"):
            bg = torch.cat([bg, torch.zeros_like(bg[..., :1])], dim=-1)
        render_colors = render_colors + (1.0 - render_alphas) * bg
    meta = {
        "means2d": means2d, "radii": radii, "depths": depths, "conics": conics, "opacities": opac,
        "tiles_per_gauss": tiles_per_gauss, "width": width, "height": height, "n_cameras": C,
        "tile_size": tile_size, "gaussian_ids": None, "tile_counts": tile_counts.reshape(C, tiles_y, tiles_x),
    }
    return render_colors, render_alphas, meta


def gsplat_available() -> bool:
    """gsplat with its CUDA extension, on a machine with CUDA (``tensors.gsplat_importable``, checked once)."""
    from ..tensors import gsplat_importable

    return torch.cuda.is_available() and gsplat_importable()


def rasterize(
    means: torch.Tensor,
    quats: torch.Tensor,
    scales: torch.Tensor,
    opacities: torch.Tensor,
    colors: torch.Tensor,
    viewmats: torch.Tensor,
    Ks: torch.Tensor,
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    eps2d: float = 0.3,
    sh_degree: int | None = None,
    packed: bool = False,
    tile_size: int | None = None,
    backgrounds: torch.Tensor | None = None,
    render_mode: Literal["RGB", "ED", "RGB+ED", "D", "RGB+D"] = "RGB",
    rasterize_mode: Literal["classic", "antialiased"] = "classic",
    backend: Literal["auto", "torch", "gsplat"] = "auto",
    chunk_elements: int = 1 << 22,
    composite: Literal["auto", "native", "fused", "autograd"] = "auto",
    **kwargs,
):
    """Render Gaussians into C cameras; same call and returns as ``gsplat.rasterization``.

    Returns ``(colors (C, H, W, D), alphas (C, H, W, 1), meta)``. ``backend``: ``torch`` (this module),
    ``gsplat`` (CUDA) or ``auto`` (gsplat when CUDA and gsplat are available and the tensors are on CUDA).
    ``tile_size`` defaults to 16 (gsplat, native) or 8 (torch composites), the faster choice for each.
    ``render_mode`` "RGB+ED"/"ED" appends/returns the expected depth (accumulated depth / alpha).
    ``composite`` (torch backend): ``native`` (the compiled C++ kernel of :mod:`gsrealblur.splat.native`,
    CPU tensors only), ``fused`` (pure torch, hand-written backward), ``autograd`` (plain autograd ops with
    checkpointing, the reference) or ``auto`` (native on CPU when the kernel builds, else fused); all give
    the same values and gradients.
    """
    if backend == "auto":
        backend = "gsplat" if means.is_cuda and gsplat_available() else "torch"
    if backend == "gsplat":
        import gsplat

        tile_size = tile_size or 16
        return gsplat.rasterization(
            means, quats, scales, opacities, colors, viewmats, Ks, width, height, near_plane=near_plane,
            far_plane=far_plane, eps2d=eps2d, sh_degree=sh_degree, packed=packed, tile_size=tile_size,
            backgrounds=backgrounds, render_mode=render_mode, rasterize_mode=rasterize_mode, **kwargs,
        )
    if backend != "torch":
        raise ValueError(f"backend must be auto, torch or gsplat, not {backend!r}")
    if composite == "auto":
        composite = "native" if not means.is_cuda and native_available() else "fused"
    if composite not in ("native", "fused", "autograd"):
        raise ValueError(f"composite must be auto, native, fused or autograd, not {composite!r}")
    if tile_size is None:  # measured on 2 CPU cores: 16 px tiles suit the native kernel, 8 px the torch composites
        tile_size = 16 if composite == "native" else 8
    if render_mode not in ("RGB", "ED", "RGB+ED", "D", "RGB+D"):
        raise ValueError(f"render_mode {render_mode!r} not supported by the torch backend")
    return _rasterize_torch(means, quats, scales, opacities, colors, viewmats, Ks, int(width), int(height), near_plane,
                            far_plane, eps2d, sh_degree, backgrounds, render_mode, rasterize_mode, tile_size, chunk_elements, composite)
