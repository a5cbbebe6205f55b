"""The Harris detector of :mod:`vgjax.tracking.detect` on PyTorch tensors, through kornia.

For frames that already live on a GPU as ``torch`` tensors (a PyTorch capture or
pre-processing pipeline): the same response (``(-1, 0, 1)`` gradients, Gaussian window,
``det - k trace²``, edge-replicated borders) and the same local maxima as
:func:`vgjax.tracking.detect.harris` / :func:`vgjax.tracking.detect.find_corners`, computed where the
tensor is, in its dtype (use float64 to match the JAX result to rounding). The subpixel
steps take the maxima as NumPy arrays (``.cpu().numpy()``).

Needs the ``kornia`` extra: ``pip install "vgjax[kornia]"``.

Reference: Harris & Stephens 1988; Xu et al. 2014, Eqs. (6)–(7); kornia's
``filters.filter2d_separable``.
"""

from __future__ import annotations

from vgjax.tracking.detect import gaussian_kernel
from vgjax.errors import InputError

__all__ = ["harris", "find_corners"]


def _modules():
    try:
        import kornia
        import torch
    except ImportError as exc:
        raise ImportError("vgjax.tracking.detect_kornia needs kornia and PyTorch: pip install 'vgjax[kornia]'") from exc
    return torch, kornia


def _as_batch(images, torch):
    if not isinstance(images, torch.Tensor):
        raise InputError(f"images must be a torch.Tensor (..., H, W), got {type(images).__name__}")
    if images.ndim < 2:
        raise InputError(f"images must have shape (..., H, W), got {tuple(images.shape)}")
    if not images.is_floating_point():
        images = images.to(torch.float64 if images.device.type == "cpu" else torch.float32)
    lead = images.shape[:-2]
    return images.reshape(-1, 1, *images.shape[-2:]), lead


def harris(images, *, sigma: float = 1.5, k: float = 0.04):
    """Harris response of ``images`` ``(..., H, W)`` (a torch tensor), as :func:`vgjax.tracking.detect.harris`.

    Returns:
        torch tensor ``(..., H, W)`` on the images' device, in their floating dtype
        (integer frames: float64 on the CPU, float32 on a GPU).
    """
    torch, kornia = _modules()
    if not sigma > 0:
        raise InputError(f"sigma must be positive, got {sigma!r}")
    x, lead = _as_batch(images, torch)
    opts = dict(dtype=x.dtype, device=x.device)
    d = torch.tensor([[-0.5, 0.0, 0.5]], **opts)  # the (-1, 0, 1) kernel, scaled to a derivative
    one = torch.ones((1, 1), **opts)
    g = torch.tensor(gaussian_kernel(float(sigma))[None], **opts)
    sep = kornia.filters.filter2d_separable
    Ix = sep(x, d, one, border_type="replicate")
    Iy = sep(x, one, d, border_type="replicate")
    Sxx = sep(Ix * Ix, g, g, border_type="replicate")
    Syy = sep(Iy * Iy, g, g, border_type="replicate")
    Sxy = sep(Ix * Iy, g, g, border_type="replicate")
    R = Sxx * Syy - Sxy**2 - k * (Sxx + Syy) ** 2
    return R.reshape(*lead, *R.shape[-2:])


def find_corners(image, *, max_corners: int = 100, min_distance: int = 5, threshold_rel: float = 0.05,
                 sigma: float = 1.5, k: float = 0.04):
    """Local maxima of :func:`harris` in one ``(H, W)`` tensor, as :func:`vgjax.tracking.detect.find_corners`.

    Returns:
        ``(N, 2)`` tensor of ``(u, v)`` pixel positions (float, on the image's device),
        strongest first.
    """
    torch, _ = _modules()
    if not isinstance(image, torch.Tensor) or image.ndim != 2:
        raise InputError(f"image must be one (H, W) torch.Tensor, got {getattr(image, 'shape', type(image).__name__)}")
    R = harris(image, sigma=sigma, k=k)
    r = int(min_distance)
    pooled = torch.nn.functional.max_pool2d(R[None, None], 2 * r + 1, stride=1, padding=r)[0, 0]
    is_max = (R >= pooled) & (R > threshold_rel * R.max()) & (R > 0)
    v, u = torch.nonzero(is_max, as_tuple=True)
    order = torch.argsort(-R[v, u])[: int(max_corners)]
    return torch.stack([u[order], v[order]], dim=1).to(R.dtype)
