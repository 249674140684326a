"""The standard 3DGS PLY (as written by the reference implementation and read by common viewers).

Properties per vertex: x y z, nx ny nz (zeros), f_dc_0..2, f_rest_0..(3*(K-1)-1) channel-major,
opacity (logit), scale_0..2 (log), rot_0..3 (quaternion wxyz). Binary little-endian.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..io import atomic_path


class PlyError(ValueError):
    """A PLY file is not a readable 3DGS splat file; the message names the file."""


def _fields(n_rest: int) -> list[str]:
    return (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(n_rest)]
            + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])


def save_ply(path: str | Path, params: dict[str, torch.Tensor]) -> None:
    """Write Gaussians (raw parameters: log scales, opacity logits, SH) as a 3DGS PLY, atomically."""
    means = params["means"].detach().cpu().float().numpy()
    n = len(means)
    sh0 = params["sh0"].detach().cpu().float().numpy().reshape(n, 3)
    shn = params["shN"].detach().cpu().float().numpy()  # (N, K-1, 3)
    rest = shn.transpose(0, 2, 1).reshape(n, -1)  # channel-major, as the reference implementation
    cols = [means, np.zeros((n, 3), np.float32), sh0, rest,
            params["opacities"].detach().cpu().float().numpy().reshape(n, 1),
            params["scales"].detach().cpu().float().numpy(), params["quats"].detach().cpu().float().numpy()]
    data = np.concatenate(cols, axis=1).astype("<f4")
    names = _fields(rest.shape[1])
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {n}\n" + "".join(f"property float {p}\n" for p in names) + "end_header\n"
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(header.encode("ascii"))
            f.write(data.tobytes())


def load_ply(path: str | Path) -> dict[str, torch.Tensor]:
    """Read a 3DGS PLY back into raw parameters (means, quats, scales, opacities, sh0, shN)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise PlyError(f"{path}: cannot read ({exc})") from exc
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise PlyError(f"{path}: not a PLY file (no 'ply' / 'end_header'); rerun train_3dgs")
    header = raw[:end].decode("ascii", errors="replace").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise PlyError(f"{path}: only binary little-endian 3DGS PLY files are supported")
    n = next((int(l.split()[2]) for l in header if l.startswith("element vertex")), None)
    props = [l.split()[2] for l in header if l.startswith("property")]
    if n is None or any(not l.startswith("property float") for l in header if l.startswith("property")):
        raise PlyError(f"{path}: expected one vertex element of float properties")
    need = {"x", "y", "z", "f_dc_0", "opacity", "scale_0", "rot_0"}
    if not need <= set(props):
        raise PlyError(f"{path}: missing 3DGS properties {sorted(need - set(props))}")
    body = raw[end + len(b"end_header\n"):]
    if len(body) != n * len(props) * 4:
        raise PlyError(f"{path}: truncated ({len(body)} bytes of vertex data, expected {n * len(props) * 4}); rerun train_3dgs")
    data = np.frombuffer(body, dtype="<f4").reshape(n, len(props))
    col = {p: i for i, p in enumerate(props)}

    def take(names):
        return torch.from_numpy(np.ascontiguousarray(data[:, [col[p] for p in names]]))

    n_rest = sum(p.startswith("f_rest_") for p in props)
    rest = take([f"f_rest_{i}" for i in range(n_rest)]).reshape(n, 3, n_rest // 3).transpose(1, 2) if n_rest else torch.zeros(n, 0, 3)
    return {
        "means": take(["x", "y", "z"]),
        "quats": take(["rot_0", "rot_1", "rot_2", "rot_3"]),
        "scales": take(["scale_0", "scale_1", "scale_2"]),
        "opacities": take(["opacity"])[:, 0],
        "sh0": take(["f_dc_0", "f_dc_1", "f_dc_2"])[:, None, :],
        "shN": rest.contiguous(),
    }
