"""The PointOE probes of examples/diagnostics (issue 11's measurements in results/README.md)."""

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples" / "diagnostics"))
oe_probes = pytest.importorskip("oe_probes")

from prbench.nn.orientation import PointOE  # noqa: E402

SMALL = dict(radii=(0.1, 0.1, 0.25, 0.5), oe_widths=(8, 8, 16, 16), conv_widths=(8, 16, 16))


def cloud(seed=0, n=256):
    return torch.rand(2, n, 3, generator=torch.Generator().manual_seed(seed)) * 2 - 1


def test_radius_scaling_is_a_reparameterisation_of_point_oe():
    torch.manual_seed(0)
    plain = PointOE(32, **SMALL).eval()
    torch.manual_seed(0)
    scaled = oe_probes.PointOERadiusScaled(32, **SMALL).eval()
    for a, b in zip(plain.state_dict().values(), scaled.state_dict().values()):
        assert torch.equal(a, b)                  # PointOE's initial weights, seed for seed
    x = cloud()
    assert not torch.allclose(plain(x), scaled(x), atol=1e-3)     # another parameterisation
    with torch.no_grad():      # the first merge's xyz columns (both taps) absorb each unit's radius
        for unit in scaled.units:
            w, c = unit.merge_z.dense.weight, 3 + unit.in_channels
            w[:, :3] *= unit.radius
            w[:, c:c + 3] *= unit.radius
    torch.testing.assert_close(scaled(x), plain(x), atol=2e-5, rtol=1e-4)


def test_the_position_probe_sees_where_a_shape_is_and_point_oe_does_not():
    torch.manual_seed(0)
    plain, probe = PointOE(32, **SMALL).eval(), oe_probes.PointOEWithPosition(32, **SMALL).eval()
    assert probe.units[0].in_channels == 3
    x = cloud(1) * 0.5
    moved = x + torch.tensor([0.3, -0.2, 0.1])
    torch.testing.assert_close(plain(moved), plain(x), atol=2e-5, rtol=1e-4)   # translation-invariant
    assert (probe(moved) - probe(x)).abs().max() > 1e-2
