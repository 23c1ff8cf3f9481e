"""Tests of the exact min-norm (MGDA) solver in lerobot_awm.policy.components.mgda (CPU, fast)."""

from __future__ import annotations

import ast
import importlib.util
import math
import sys
from pathlib import Path

import pytest
import torch

_MGDA_PATH = Path(__file__).resolve().parents[1] / "lerobot_awm" / "policy" / "components" / "mgda.py"


def _load_mgda():
    """The solver is torch-only: load the file on its own, without the package __init__ (which
    imports LeRobot, ~20 s), unless the package module is already imported."""
    if "lerobot_awm.policy.components.mgda" in sys.modules:
        return sys.modules["lerobot_awm.policy.components.mgda"]
    name = "_lerobot_awm_mgda_standalone"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, _MGDA_PATH)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


mgda = _load_mgda()
gradient_normalizers = mgda.gradient_normalizers
min_norm_weights = mgda.min_norm_weights
min_norm_weights_from_gram = mgda.min_norm_weights_from_gram

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

F64 = torch.float64


def test_solver_module_imports_only_torch_and_stdlib():
    tree = ast.parse(_MGDA_PATH.read_text())
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, "no relative imports (keeps the module standalone)"
            roots.add(node.module.split(".")[0])
    assert roots <= {"__future__", "math", "collections", "torch"}, roots


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def _grid(n: int, divisions: int) -> torch.Tensor:
    """All simplex points with coordinates in {0, 1/divisions, ..., 1}: (M, n) float64."""
    if n == 2:
        t = torch.linspace(0, 1, divisions + 1, dtype=F64)
        return torch.stack([t, 1 - t], 1)
    i, j = torch.meshgrid(torch.arange(divisions + 1), torch.arange(divisions + 1), indexing="ij")
    keep = (i + j) <= divisions
    i, j = i[keep].to(F64), j[keep].to(F64)
    return torch.stack([i, j, divisions - i - j], 1) / divisions


GRID = {2: _grid(2, 20000), 3: _grid(3, 300)}


def _gram(grads) -> torch.Tensor:
    stacked = torch.stack([g.reshape(-1).to(F64) for g in grads])
    return stacked @ stacked.T


def _quad(gram: torch.Tensor, lam: torch.Tensor) -> torch.Tensor:
    """lambda^T gram lambda, batched over leading dims of lam."""
    return ((lam @ gram) * lam).sum(-1)


def _assert_simplex(lam: torch.Tensor, n: int, tol: float = 1e-12):
    assert lam.shape == (n,)
    assert torch.isfinite(lam).all(), lam
    assert (lam >= 0).all(), lam
    assert abs(float(lam.sum()) - 1.0) <= tol, lam


def _assert_kkt(grads, lam, rtol: float = 1e-9):
    """Common descent <g_i, d> >= |d|^2 for all i, with equality where lambda_i > 0.

    These are exactly the KKT conditions of min |d|^2 over the simplex, so passing certifies that
    lam is a global minimiser (not just a feasible point)."""
    stacked = torch.stack([g.reshape(-1).to(F64) for g in grads])
    d = lam.to(F64) @ stacked
    dd = float(d @ d)
    gd = stacked @ d  # (n,)
    scale = float((stacked * stacked).sum(1).max())
    tol = rtol * max(scale, 1e-300)
    assert (gd >= dd - tol).all(), (gd, dd)
    active = lam > 1e-7
    assert (gd[active] - dd).abs().max() <= tol * 1e3 + 1e-6 * scale, (gd, dd, lam)


def _random_case(gen: torch.Generator, n: int) -> list[torch.Tensor]:
    """Mixture of regimes so that vertex, edge and interior optima all occur."""
    dim = [1, 2, 3, 5, 40][int(torch.randint(0, 5, (1,), generator=gen))]
    kind = int(torch.randint(0, 4, (1,), generator=gen))
    g = torch.randn(n, dim, generator=gen, dtype=F64)
    if kind == 1:  # common offset: the hull is away from 0, min-norm point often interior
        g = g * 0.3 + 2.0 * torch.randn(1, dim, generator=gen, dtype=F64)
    elif kind == 2:  # very different magnitudes: vertex optima
        g = g * torch.exp(3 * torch.randn(n, 1, generator=gen, dtype=F64))
    elif kind == 3:  # mild offset: edges
        g = g + torch.randn(1, dim, generator=gen, dtype=F64)
    return list(g)


# ---------------------------------------------------------------------------------------------
# exactness against brute force
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [2, 3])
def test_agrees_with_brute_force_grid(n):
    gen = torch.Generator().manual_seed(1234 + n)
    kinds = {1: 0, 2: 0, 3: 0}  # number of strictly positive weights at the optimum
    for _ in range(300):
        grads = _random_case(gen, n)
        lam = min_norm_weights(grads).to(F64)
        _assert_simplex(lam, n)
        gram = _gram(grads)
        scale = float(gram.diagonal().max())
        vals = _quad(gram, GRID[n])
        f_grid, k = vals.min(0)
        f = float(_quad(gram, lam))
        # never worse than the best grid point (the grid contains every vertex and edge endpoint)
        assert f <= float(f_grid) + 1e-10 * scale, (grads, lam, GRID[n][k])
        # and where the minimiser is unique and well conditioned, it is near the grid argmin
        evals = torch.linalg.eigvalsh(gram / scale)
        if float(evals.min()) > 0.05:
            assert (lam - GRID[n][k]).abs().max() <= 0.05, (lam, GRID[n][k])
        _assert_kkt(grads, lam)
        kinds[int((lam > 1e-9).sum())] += 1
    # the random set really exercises vertex, edge/segment-interior and (for 3) simplex-interior optima
    assert kinds[1] >= 10 and kinds[2] >= 10, kinds
    if n == 3:
        assert kinds[3] >= 10, kinds


def test_constructed_vertex_edge_interior_optima():
    e1, e2, e3 = torch.eye(3, dtype=F64)
    # vertex: g1 short, and both others have positive projection beyond it
    lam = min_norm_weights([0.1 * e1, e1 + e2, e1 - e2 + e3])
    assert torch.allclose(lam, torch.tensor([1.0, 0, 0], dtype=F64), atol=1e-12)
    # edge: min-norm point of [e1, e2] is the midpoint; g3 lies far on the far side
    lam = min_norm_weights([e1, e2, 5 * (e1 + e2) + e3])
    assert torch.allclose(lam, torch.tensor([0.5, 0.5, 0], dtype=F64), atol=1e-12)
    # interior, d != 0: the triangle's closest point to 0 is its centroid-ish point
    c = 2.0 * e3
    grads = [c + e1, c + e2, c - e1 - e2]
    lam = min_norm_weights(grads)
    assert torch.allclose(lam, torch.full((3,), 1 / 3, dtype=F64), atol=1e-12)
    d = lam @ torch.stack(grads)
    assert torch.allclose(d, c, atol=1e-12)
    # interior with a singular Gram matrix (3 vectors in a plane, 0 strictly inside their hull):
    # no edge reaches d = 0, only the KKT interior solution does
    grads = [e1, e2, -0.5 * (e1 + e2)]
    lam = min_norm_weights(grads)
    assert torch.allclose(lam, torch.tensor([0.25, 0.25, 0.5], dtype=F64), atol=1e-12)
    assert float((lam @ torch.stack(grads)).norm()) < 1e-12


def test_two_gradient_closed_form():
    g1 = torch.tensor([1.0, 0.0], dtype=F64)
    g2 = torch.tensor([0.5, 1.0], dtype=F64)
    # min over t of |t g1 + (1 - t) g2|^2: t = (G22 - G12) / |g1 - g2|^2 = 0.75 / 1.25
    assert torch.allclose(min_norm_weights([g1, g2]), torch.tensor([0.6, 0.4], dtype=F64), atol=1e-15)
    assert torch.allclose(min_norm_weights([g2, g1]), torch.tensor([0.4, 0.6], dtype=F64), atol=1e-15)


def test_from_gram_matches_grad_version_and_is_scale_invariant():
    gen = torch.Generator().manual_seed(7)
    for n in (2, 3):
        for _ in range(50):
            grads = _random_case(gen, n)
            gram = _gram(grads)
            lam = min_norm_weights_from_gram(gram)
            assert torch.allclose(lam, min_norm_weights(grads), atol=1e-9)
            scale = float(gram.diagonal().max())
            unique = float(torch.linalg.eigvalsh(gram / scale).min()) > 1e-3  # strictly convex QP
            for c in (1e-30, 1e30):
                lam_c = min_norm_weights_from_gram(c * gram)
                _assert_simplex(lam_c, n)
                _assert_kkt(grads, lam_c)  # optimal for the unscaled problem too
                if unique:
                    assert torch.allclose(lam_c, lam, atol=1e-9)


def test_chunked_gram_equals_unchunked(monkeypatch):
    gen = torch.Generator().manual_seed(3)
    grads = [torch.randn(4, 25, generator=gen) + 1.0 for _ in range(3)]  # non-flat shapes, float32
    ref = min_norm_weights(grads)
    monkeypatch.setattr(mgda, "_CHUNK", 7)  # 100 elements -> 15 chunks
    assert torch.allclose(min_norm_weights(grads), ref, atol=1e-6)
    assert ref.dtype == torch.float32 and ref.device == grads[0].device


def test_accepts_stacked_tensor_and_returns_dtype():
    g = torch.randn(3, 10, dtype=F64)
    lam = min_norm_weights(g)
    assert lam.dtype == F64
    assert torch.allclose(lam, min_norm_weights(list(g)))
    assert min_norm_weights(g.half()).dtype == torch.float32


# ---------------------------------------------------------------------------------------------
# common descent property
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("dim", [3, 64, 1000])
def test_common_descent_property(n, dim):
    gen = torch.Generator().manual_seed(dim * 10 + n)
    for _ in range(40):
        g = torch.randn(n, dim, generator=gen, dtype=F64) + torch.randn(1, dim, generator=gen, dtype=F64)
        lam = min_norm_weights(list(g))
        _assert_kkt(list(g), lam)
        # a small plain gradient step along -d does not increase any (linear) loss L_i(x) = <g_i, x>
        d = lam @ g
        assert ((g @ (-1e-3 * d)) <= 1e-12).all()


def test_weights_not_optimal_are_rejected_by_the_kkt_check():
    """Guard against a tautological KKT check: uniform weights on an edge case violate it."""
    e1, e2, e3 = torch.eye(3, dtype=F64)
    grads = [e1, e2, 5 * (e1 + e2) + e3]
    with pytest.raises(AssertionError):
        _assert_kkt(grads, torch.full((3,), 1 / 3, dtype=F64))


# ---------------------------------------------------------------------------------------------
# degenerate inputs
# ---------------------------------------------------------------------------------------------
def test_zero_gradient_is_pareto_stationary():
    g = torch.tensor([1.0, 2.0, 3.0], dtype=F64)
    z = torch.zeros(3, dtype=F64)
    lam = min_norm_weights([z, g])
    assert torch.equal(lam, torch.tensor([1.0, 0.0], dtype=F64))
    lam = min_norm_weights([g, -g + 1, z])
    _assert_simplex(lam, 3)
    assert float((lam @ torch.stack([g, -g + 1, z])).norm()) == 0.0
    for n in (2, 3):  # all zero: any weighting is optimal, uniform is returned
        lam = min_norm_weights([z] * n)
        assert torch.allclose(lam, torch.full((n,), 1 / n, dtype=F64))


def test_identical_gradients_give_uniform_weights():
    g = torch.randn(17, dtype=F64)
    assert torch.allclose(min_norm_weights([g, g]), torch.full((2,), 0.5, dtype=F64))
    assert torch.allclose(min_norm_weights([g, g, g]), torch.full((3,), 1 / 3, dtype=F64))
    # two identical, one different: still optimal (KKT) and on the simplex
    grads = [g, g, g + torch.randn(17, dtype=F64)]
    lam = min_norm_weights(grads)
    _assert_simplex(lam, 3)
    _assert_kkt(grads, lam)


def test_collinear_gradients():
    g = torch.tensor([3.0, -1.0], dtype=F64)
    lam = min_norm_weights([g, -2 * g])  # opposite: d = 0 at lambda = (2/3, 1/3)
    assert torch.allclose(lam, torch.tensor([2 / 3, 1 / 3], dtype=F64), atol=1e-15)
    lam = min_norm_weights([g, -g])
    assert torch.allclose(lam, torch.tensor([0.5, 0.5], dtype=F64))
    grads = [g, 2 * g, -g]
    lam = min_norm_weights(grads)
    _assert_simplex(lam, 3)
    assert float((lam @ torch.stack(grads)).norm()) < 1e-12
    grads = [g, 2 * g, 3 * g]  # same direction: shortest vector wins
    assert torch.allclose(min_norm_weights(grads), torch.tensor([1.0, 0, 0], dtype=F64))


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_gradient_is_dropped(bad):
    g1 = torch.tensor([1.0, 0.0], dtype=F64)
    g2 = torch.tensor([0.5, 1.0], dtype=F64)
    gb = torch.tensor([bad, 1.0], dtype=F64)
    lam = min_norm_weights([g1, gb, g2])
    _assert_simplex(lam, 3)
    assert lam[1] == 0
    assert torch.allclose(lam[[0, 2]], min_norm_weights([g1, g2]))
    lam = min_norm_weights([gb, g2])
    assert torch.equal(lam, torch.tensor([0.0, 1.0], dtype=F64))
    for n in (2, 3):  # nothing usable: uniform
        lam = min_norm_weights([gb] * n)
        assert torch.allclose(lam, torch.full((n,), 1 / n, dtype=F64))
    for mode in mgda.NORMALIZATIONS:
        lam = min_norm_weights([g1, gb, g2], normalize=mode, losses=[1.0, 2.0, 3.0])
        _assert_simplex(lam, 3)
        assert lam[1] == 0


def test_overflowing_gram_and_float32_inputs():
    big = torch.tensor([1e200, 1e200], dtype=F64)  # finite, but |g|^2 overflows float64
    lam = min_norm_weights([big, torch.tensor([1.0, -1.0], dtype=F64)])
    _assert_simplex(lam, 2)
    # float32 extremes do not overflow in the float64 Gram
    g = torch.tensor([3e38, -3e38], dtype=torch.float32)
    lam = min_norm_weights([g, -g])
    _assert_simplex(lam, 2, tol=1e-6)
    assert torch.allclose(lam, torch.tensor([0.5, 0.5]))


def test_from_gram_non_finite_entries():
    gram = torch.tensor([[1.0, 0.2, float("nan")], [0.2, 2.0, 0.1], [float("nan"), 0.1, 3.0]], dtype=F64)
    lam = min_norm_weights_from_gram(gram)  # broken pair (0, 2): both dropped
    assert torch.equal(lam, torch.tensor([0.0, 1.0, 0.0], dtype=F64))
    gram = torch.full((3, 3), float("nan"), dtype=F64)
    assert torch.allclose(min_norm_weights_from_gram(gram), torch.full((3,), 1 / 3, dtype=F64))


def test_nan_loss_drops_its_gradient():
    g = [torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0]), torch.tensor([1.0, 1.0])]
    lam = min_norm_weights(g, normalize="loss", losses=[1.0, float("nan"), 1.0])
    assert lam[1] == 0
    _assert_simplex(lam, 3, tol=1e-6)


# ---------------------------------------------------------------------------------------------
# normalisation modes
# ---------------------------------------------------------------------------------------------
def test_l2_normalisation_is_per_gradient_scale_invariant():
    gen = torch.Generator().manual_seed(11)
    for n in (2, 3):
        for _ in range(30):
            g = torch.randn(n, 6, generator=gen, dtype=F64) + 0.5
            s = torch.exp(3 * torch.randn(n, 1, generator=gen, dtype=F64))
            lam = min_norm_weights(list(g), normalize="l2")
            assert torch.allclose(min_norm_weights(list(g * s), normalize="l2"), lam, atol=1e-9)
            unit = g / g.norm(dim=1, keepdim=True)
            assert torch.allclose(min_norm_weights(list(unit)), lam, atol=1e-9)
    # ... while "none" is not (so the check above can fail)
    g = [torch.tensor([1.0, 0.0], dtype=F64), torch.tensor([0.0, 1.0], dtype=F64)]
    assert torch.allclose(min_norm_weights(g), torch.tensor([0.5, 0.5], dtype=F64))
    g_scaled = [10 * g[0], g[1]]
    assert not torch.allclose(min_norm_weights(g_scaled), torch.tensor([0.5, 0.5], dtype=F64))
    assert torch.allclose(min_norm_weights(g_scaled, normalize="l2"), torch.tensor([0.5, 0.5], dtype=F64))


def test_loss_and_loss_plus_normalisation():
    gen = torch.Generator().manual_seed(5)
    for n in (2, 3):
        for _ in range(30):
            g = torch.randn(n, 5, generator=gen, dtype=F64) + 0.3
            losses = torch.rand(n, generator=gen, dtype=F64) * 5 + 0.1
            lam = min_norm_weights(list(g), normalize="loss", losses=losses)
            assert torch.allclose(lam, min_norm_weights(list(g / losses[:, None])), atol=1e-9)
            lam = min_norm_weights(list(g), normalize="loss+", losses=list(losses))  # list of 0-d tensors
            ref = min_norm_weights(list(g / (losses[:, None] * g.norm(dim=1, keepdim=True))))
            assert torch.allclose(lam, ref, atol=1e-9)
            nrm = gradient_normalizers(list(g), "loss+", losses=losses.tolist())
            assert torch.allclose(nrm, losses * g.norm(dim=1))
            assert torch.allclose(gradient_normalizers(list(g), "l2"), g.norm(dim=1))
            assert torch.allclose(gradient_normalizers(list(g), "loss", losses=losses), losses)
            assert torch.equal(gradient_normalizers(list(g)), torch.ones(n, dtype=F64))


def test_normalised_weights_over_normalisers_keep_common_descent():
    """Documented recipe: loss weights lambda_i / n_i step along the normalised min-norm direction."""
    gen = torch.Generator().manual_seed(9)
    for mode in ("l2", "loss", "loss+"):
        for n in (2, 3):
            for _ in range(30):
                g = (torch.randn(n, 8, generator=gen, dtype=F64) + 0.5) * torch.exp(
                    2 * torch.randn(n, 1, generator=gen, dtype=F64)
                )
                losses = (torch.rand(n, generator=gen, dtype=F64) + 0.05).tolist()
                lam = min_norm_weights(list(g), normalize=mode, losses=losses)
                w = lam / gradient_normalizers(list(g), mode, losses=losses)
                step = (w / w.sum()) @ g
                assert ((g @ step) >= -1e-9 * float((g * g).sum(1).max())).all()


def test_normalised_weights_used_as_is_can_increase_a_loss():
    """Documented caveat: Sener & Koltun's convention (lambda as loss weights) has no guarantee."""
    g1 = torch.tensor([100.0, 0.0], dtype=F64)
    g2 = torch.tensor([-0.9, 0.1], dtype=F64)
    lam = min_norm_weights([g1, g2], normalize="l2")
    step = lam[0] * g1 + lam[1] * g2
    assert float(g2 @ step) < 0  # stepping along -step increases L2 to first order
    w = lam / gradient_normalizers([g1, g2], "l2")
    step = w[0] * g1 + w[1] * g2
    assert float(g1 @ step) >= 0 and float(g2 @ step) >= 0


def test_zero_gradient_under_norm_based_modes():
    g = torch.tensor([1.0, 2.0], dtype=F64)
    z = torch.zeros(2, dtype=F64)
    for mode in ("l2", "loss+"):
        lam = min_norm_weights([g, z], normalize=mode, losses=[1.0, 1.0])
        assert torch.equal(lam, torch.tensor([0.0, 1.0], dtype=F64))
        nrm = gradient_normalizers([g, z], mode, losses=[1.0, 1.0])
        assert nrm[1] == 1.0 and torch.isfinite(nrm).all()


# ---------------------------------------------------------------------------------------------
# invalid inputs
# ---------------------------------------------------------------------------------------------
def test_invalid_inputs_raise_value_error_naming_the_argument():
    g = torch.randn(4)
    with pytest.raises(ValueError, match="grads"):
        min_norm_weights([g])
    with pytest.raises(ValueError, match="grads"):
        min_norm_weights([g] * 4)
    with pytest.raises(ValueError, match="grads"):
        min_norm_weights([g, torch.randn(5)])
    with pytest.raises(ValueError, match="grads"):
        min_norm_weights([g, torch.randn(2, 2)])  # same numel, different shape
    with pytest.raises(ValueError, match="grads"):
        min_norm_weights([g, [1.0, 2.0, 3.0, 4.0]])
    with pytest.raises(ValueError, match="grads"):
        min_norm_weights(g)  # a single 1-D tensor
    with pytest.raises(ValueError, match="grads"):
        min_norm_weights([torch.empty(0), torch.empty(0)])
    with pytest.raises(ValueError, match="normalize"):
        min_norm_weights([g, g], normalize="L2")
    with pytest.raises(ValueError, match="normalize"):
        gradient_normalizers([g, g], normalize="mean")
    with pytest.raises(ValueError, match="losses"):
        min_norm_weights([g, g], normalize="loss")
    with pytest.raises(ValueError, match="losses"):
        min_norm_weights([g, g], normalize="loss+", losses=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="losses"):
        min_norm_weights([g, g], normalize="loss", losses=[1.0, -0.5])
    with pytest.raises(ValueError, match="losses"):
        min_norm_weights([g, g], normalize="loss", losses=[0.0, 1.0])
    with pytest.raises(ValueError, match="gram"):
        min_norm_weights_from_gram(torch.eye(4))
    with pytest.raises(ValueError, match="gram"):
        min_norm_weights_from_gram(torch.ones(2, 3))
    with pytest.raises(ValueError, match="gram"):
        min_norm_weights_from_gram(torch.ones(3))


# ---------------------------------------------------------------------------------------------
# property-based
# ---------------------------------------------------------------------------------------------
_finite = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False, allow_infinity=False)


@st.composite
def _grads(draw, elements=_finite):
    n = draw(st.integers(2, 3))
    dim = draw(st.integers(1, 6))
    rows = [draw(st.lists(elements, min_size=dim, max_size=dim)) for _ in range(n)]
    return [torch.tensor(r, dtype=F64) for r in rows]


@settings(max_examples=150, deadline=None)
@given(_grads())
def test_property_exact_minimiser(grads):
    lam = min_norm_weights(grads)
    n = len(grads)
    _assert_simplex(lam, n)
    _assert_kkt(grads, lam, rtol=1e-8)
    gram = _gram(grads)
    # no vertex or grid point is better
    assert float(_quad(gram, lam)) <= (
        float(_quad(gram, GRID[n][:: 7 if n == 3 else 50]).min()) + 1e-9 * float(gram.diagonal().max())
    )


@settings(max_examples=100, deadline=None)
@given(
    _grads(elements=st.floats(allow_nan=True, allow_infinity=True, width=32)),
    st.sampled_from(mgda.NORMALIZATIONS),
    st.lists(st.floats(min_value=1e-6, max_value=1e6) | st.just(math.nan), min_size=3, max_size=3),
)
def test_property_never_crashes_and_stays_on_simplex(grads, mode, losses):
    lam = min_norm_weights(grads, normalize=mode, losses=losses[: len(grads)])
    _assert_simplex(lam, len(grads))
