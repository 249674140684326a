"""The pure-torch rasterizer: analytic single Gaussian, depth-ordered compositing, gradients, gsplat parity."""

import math

import numpy as np
import pytest
import torch

from gsrealblur.splat.rasterize import quat_scale_to_covar, rasterize
from gsrealblur.splat.sh import eval_sh, rgb_to_sh0


# Every composite passes the same tests: the native C++ kernel, and the pure-torch fused and autograd paths.
COMPOSITES = ["native", "fused", "autograd"]


def camera(W, H, f, dtype=torch.float64):
    K = torch.tensor([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1]], dtype=dtype)[None]
    return torch.eye(4, dtype=dtype)[None], K


def one(mean, scale, opacity, color, dtype=torch.float64, quat=(1.0, 0, 0, 0)):
    t = lambda x: torch.tensor(x, dtype=dtype)  # noqa: E731
    return t([mean]), t([quat]), t([scale]), t([opacity]), t([color])


@pytest.mark.parametrize("composite", COMPOSITES)
def test_single_gaussian_matches_the_analytic_projection(composite):
    W, H, f = 48, 40, 60.0
    V, K = camera(W, H, f)
    z, sx, sy = 4.0, 0.2, 0.1
    mean, opacity = (0.3, -0.2, z), 0.8
    img, alpha, meta = rasterize(*one(mean, (sx, sy, 0.05), opacity, (1.0, 0.5, 0.25)), V, K, W, H, composite=composite)
    # analytic: axis-aligned Gaussian at depth z; Jacobian at (x, y, z) = f/z [[1, 0, -x/z], [0, 1, -y/z]]
    x, y = mean[0], mean[1]
    J = f / z * np.array([[1, 0, -x / z], [0, 1, -y / z]])
    cov = J @ np.diag([sx**2, sy**2, 0.05**2]) @ J.T + 0.3 * np.eye(2)
    u0, v0 = f * x / z + W / 2, f * y / z + H / 2
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d = np.stack([jj - u0, ii - v0], -1)
    q = np.einsum("hwi,ij,hwj->hw", d, np.linalg.inv(cov), d)
    a = np.minimum(0.99, opacity * np.exp(-0.5 * q))
    a[a < 1 / 255] = 0
    np.testing.assert_allclose(alpha[0, ..., 0].numpy(), a, atol=1e-10)
    np.testing.assert_allclose(img[0].numpy(), a[..., None] * np.array([1.0, 0.5, 0.25]), atol=1e-10)
    np.testing.assert_allclose(meta["means2d"][0, 0].detach().numpy(), [u0, v0], atol=1e-10)


@pytest.mark.parametrize("composite", COMPOSITES)
def test_two_gaussians_composite_in_depth_order_whatever_the_input_order(composite):
    W, H, f = 32, 32, 40.0
    V, K = camera(W, H, f)
    near = one((0, 0, 3.0), (0.3, 0.3, 0.3), 0.7, (1.0, 0, 0))
    far = one((0, 0, 6.0), (0.6, 0.6, 0.6), 0.9, (0, 1.0, 0))
    both = [torch.cat([a, b]) for a, b in zip(near, far)]
    swapped = [torch.cat([b, a]) for a, b in zip(near, far)]
    img1, alpha1, _ = rasterize(*both, V, K, W, H, composite=composite)
    img2, alpha2, _ = rasterize(*swapped, V, K, W, H, composite=composite)
    torch.testing.assert_close(img1, img2)
    c = img1[0, 16, 16]  # pixel centre (16.5, 16.5) is half a pixel from both centres
    a_near = float(rasterize(*near, V, K, W, H, composite=composite)[1][0, 16, 16, 0])
    a_far = float(rasterize(*far, V, K, W, H, composite=composite)[1][0, 16, 16, 0])
    assert c[0].item() == pytest.approx(a_near)
    assert c[1].item() == pytest.approx((1 - a_near) * a_far)
    assert alpha1[0, 16, 16, 0].item() == pytest.approx(1 - (1 - a_near) * (1 - a_far))


@pytest.mark.parametrize("composite", COMPOSITES)
def test_background_expected_depth_and_transmittance_cutoff(composite):
    W, H, f = 16, 16, 20.0
    V, K = camera(W, H, f)
    g = one((0, 0, 5.0), (1.0, 1.0, 1.0), 0.5, (0.2, 0.4, 0.6))
    bg = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    img, alpha, _ = rasterize(*g, V, K, W, H, composite=composite, backgrounds=bg, render_mode="RGB+ED")
    a = alpha[0, 8, 8, 0]
    torch.testing.assert_close(img[0, 8, 8, :3], a * torch.tensor([0.2, 0.4, 0.6], dtype=torch.float64) + (1 - a) * bg[0])
    assert img[0, 8, 8, 3].item() == pytest.approx(5.0)  # expected depth of a single Gaussian is its depth
    # three nearly opaque layers at one place: compositing stops before transmittance would reach 1e-4
    layer = one((0, 0, 5.0), (1.0, 1.0, 1.0), 0.999, (1.0, 1.0, 1.0))
    a = float(rasterize(*layer, V, K, W, H, composite=composite)[1][0, 8, 8, 0])
    assert (1 - a) ** 3 < 1e-4 < (1 - a) ** 2
    _, alpha, _ = rasterize(*[torch.cat([x] * 3) for x in layer], V, K, W, H, composite=composite)
    assert alpha[0, 8, 8, 0].item() == pytest.approx(1 - (1 - a) ** 2)  # the third layer is not composited


def test_sh_colours():
    W, H, f = 16, 16, 20.0
    V, K = camera(W, H, f)
    mean, quat, scale, opac, _ = one((0, 0, 5.0), (1.0, 1.0, 1.0), 0.9, (0, 0, 0))
    sh = torch.zeros(1, 16, 3, dtype=torch.float64)
    sh[0, 0] = rgb_to_sh0(torch.tensor([0.3, 0.6, 0.9], dtype=torch.float64))
    sh[0, 3] = torch.tensor([0.1, 0.0, 0.0])  # degree-1 x term: colour depends on the view direction's x
    img, alpha, _ = rasterize(mean, quat, scale, opac, sh, V, K, W, H, sh_degree=1)
    expected = eval_sh(1, sh[0], torch.tensor([0.0, 0, 1], dtype=torch.float64)) + 0.5
    torch.testing.assert_close(img[0, 8, 8] / alpha[0, 8, 8], expected, atol=1e-9, rtol=0)


def random_scene(n, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g, dtype=dtype) * 0.4 + torch.tensor([0, 0, 4.0], dtype=dtype)
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = torch.rand(n, 3, generator=g, dtype=dtype) * 0.5 + 0.4
    opac = torch.rand(n, generator=g, dtype=dtype) * 0.5 + 0.2
    colors = torch.rand(n, 3, generator=g, dtype=dtype)
    return means, quats, scales, opac, colors


@pytest.mark.parametrize("composite", COMPOSITES)
def test_gradients_match_finite_differences(composite):
    """Large, soft Gaussians on a tiny image: no alpha cut-off nearby, so the render is smooth."""
    W, H, f = 10, 8, 8.0
    V, K = camera(W, H, f)
    c, s = math.cos(0.05), math.sin(0.05)
    V = torch.tensor([[[c, 0, s, 0.05], [0, 1, 0, -0.02], [-s, 0, c, 0.1], [0, 0, 0, 1]]], dtype=torch.float64)
    params = [p.requires_grad_() for p in random_scene(3)]
    weights = torch.rand(1, H, W, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(1))

    def loss(means, quats, scales, opac, colors, viewmat):
        img, alpha, _ = rasterize(means, quats, scales, opac, colors, viewmat, K, W, H, composite=composite)
        return (torch.cat([img, alpha], -1) * weights).sum()

    assert torch.autograd.gradcheck(loss, (*params, V.clone().requires_grad_()), eps=1e-6, atol=1e-6, rtol=1e-4)


def test_native_and_fused_composites_agree_with_autograd_on_a_busy_scene():
    W, H, f = 64, 48, 50.0
    V, K = camera(W, H, f)
    base = random_scene(400, seed=3)
    base = (base[0], base[1], base[2] * 0.2, base[3], base[4])
    out = {}
    for mode in COMPOSITES:
        params = [p.clone().requires_grad_() for p in base]
        img, alpha, _ = rasterize(*params, V, K, W, H, composite=mode, chunk_elements=20000)
        (img.square().sum() + alpha.sum()).backward()
        out[mode] = (img.detach(), [p.grad for p in params])
    for mode in ("native", "fused"):
        torch.testing.assert_close(out[mode][0], out["autograd"][0])
        for a, b in zip(out[mode][1], out["autograd"][1]):
            torch.testing.assert_close(a, b)


def test_native_kernel_is_built_and_chosen_by_default():
    """make test builds the kernel; if it cannot be built here the fallback must be deliberate."""
    import os

    from gsrealblur.splat.native import native_available

    if os.environ.get("GSREALBLUR_NATIVE") == "0":
        pytest.skip("native kernel disabled by GSREALBLUR_NATIVE=0")
    assert native_available()
    W, H, f = 32, 24, 30.0
    V, K = camera(W, H, f, torch.float32)
    scene = random_scene(50, seed=5, dtype=torch.float32)
    img_auto = rasterize(*scene, V, K, W, H)[0]
    torch.testing.assert_close(img_auto, rasterize(*scene, V, K, W, H, composite="native")[0], rtol=0, atol=0)
    torch.testing.assert_close(img_auto, rasterize(*scene, V, K, W, H, composite="fused")[0], rtol=1e-5, atol=1e-6)


def test_chunking_does_not_change_the_image():
    W, H, f = 64, 48, 50.0
    V, K = camera(W, H, f, torch.float32)
    scene = random_scene(500, seed=4, dtype=torch.float32)
    scene = (scene[0], scene[1], scene[2] * 0.2, scene[3], scene[4])
    big, _, _ = rasterize(*scene, V, K, W, H)
    small, _, _ = rasterize(*scene, V, K, W, H, chunk_elements=5000)
    torch.testing.assert_close(big, small)


def test_covariance_from_quaternion_and_scale():
    q = torch.tensor([[math.cos(math.pi / 8), 0, 0, math.sin(math.pi / 8)]], dtype=torch.float64)  # 45 deg about z
    cov = quat_scale_to_covar(q, torch.tensor([[2.0, 1.0, 0.5]], dtype=torch.float64))[0]
    r = torch.tensor([[math.sqrt(0.5), -math.sqrt(0.5), 0], [math.sqrt(0.5), math.sqrt(0.5), 0], [0, 0, 1]], dtype=torch.float64)
    torch.testing.assert_close(cov, r @ torch.diag(torch.tensor([4.0, 1.0, 0.25], dtype=torch.float64)) @ r.T)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="gsplat parity needs CUDA")
def test_parity_with_gsplat():
    gsplat = pytest.importorskip("gsplat")
    W, H, f = 128, 96, 100.0
    V, K = camera(W, H, f, torch.float32)
    scene = random_scene(2000, seed=5, dtype=torch.float32)
    scene = (scene[0], scene[1], scene[2] * 0.05, scene[3], scene[4])
    ref, ref_alpha, _ = gsplat.rasterization(*[x.cuda() for x in scene], V.cuda(), K.cuda(), W, H)
    ours, alpha, _ = rasterize(*scene, V, K, W, H, backend="torch")
    assert (ours - ref.cpu()).abs().max() < 2e-3
    assert (alpha - ref_alpha.cpu()).abs().max() < 2e-3
