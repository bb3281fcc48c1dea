"""Device consistency at the render/loss boundary (issue 13 item 6), on a CPU-only machine.

Everything the optimization combines with the texture must live on the texture's device. On a
CUDA machine a CPU tensor there is a crash; on the CPU nothing shows. The ``meta`` device
makes it show here: an elementwise operation between a ``meta`` tensor and a CPU tensor of
the same shape raises ("Tensor on device cpu is not on the expected device meta"), so a
texture on ``meta`` goes through the render step only if every tensor it meets was moved.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from sb_mitsuba.config import make_config
from sb_mitsuba.render.fragments import render_fragments
from sb_mitsuba.scene.views import make_views


def test_meta_device_catches_a_cpu_tensor_next_to_the_texture():
    """The premise: mixing devices raises even with the CPU-only torch."""
    with pytest.raises(RuntimeError, match="device"):
        torch.zeros(4, 4, 3, device="meta") * torch.ones(4, 4, 3)


@pytest.fixture(scope="module")
def frags(spot):
    return render_fragments(spot.mesh, make_views(spot.mesh.vertices, 2, 32))


@pytest.mark.parametrize("k", [1, 2])
def test_optimization_render_step_moves_fragments_to_the_textures_device(spot, frags, k):
    from sb_mitsuba.optim import optimize

    cfg = make_config("tiny", supersample=k)
    sub = (None if k == 1 else  # the sub-pixel fragments of a k·R film (Config.supersample)
           render_fragments(spot.mesh, make_views(spot.mesh.vertices, 2, 32 * k)))
    data = SimpleNamespace(fragments=frags,  # the ScaleData fields _render reads
                           sampling={"filter_type": "nearest", "wrap_mode": "clamp"},
                           subpixel=sub)
    tex = torch.zeros(64, 64, 3, device="meta")
    for view in range(len(frags)):
        win = (slice(4, 28), slice(0, 32))
        img = optimize._render(cfg, data, tex, view, 0, None, win)
        assert img.device == tex.device and tuple(img.shape) == (24, 32, 3)

