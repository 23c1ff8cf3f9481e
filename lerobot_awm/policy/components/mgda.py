"""Exact min-norm (MGDA) solver for 2 or 3 task gradients (Sener & Koltun, 2018).

Given task gradients g_1..g_n (n in {2, 3}), find the convex weights lambda (lambda_i >= 0,
sum_i lambda_i = 1) minimising |d|^2 with d = sum_i lambda_i g_i, i.e. the min-norm point of the
convex hull of the gradients. The problem only depends on the Gram matrix G_ij = <g_i, g_j>:
|d|^2 = lambda^T G lambda, a convex QP over the simplex, solved here exactly:

* n = 2: closed form, lambda_1 = clip((G_22 - G_12) / |g_1 - g_2|^2, 0, 1).
* n = 3: the candidates are the interior stationary point of the simplex plane (KKT with only the
  equality constraint active: the bordered linear system of G) when it is feasible, and the closed
  form on each of the three edges (which covers the vertices). The global minimum is among them; the
  one returned is the candidate that satisfies the optimality (KKT) conditions below best.

Guarantee (and its limits). The exact minimiser satisfies the KKT conditions
<g_i, d> = (G lambda)_i >= lambda^T G lambda = |d|^2 for every i (equality where lambda_i > 0), so
a plain gradient step along -d does not increase any of the losses to first order, and d = 0 exactly
at a Pareto-stationary point (0 in the convex hull of the gradients). This holds only for the exact
gradients with respect to the parameters that the step updates. It does NOT hold for
* the MGDA-UB shortcut (gradients with respect to a shared representation, not the parameters),
* approximate solvers (e.g. a few Frank-Wolfe iterations),
* optimisers that rescale the step per parameter (Adam/AdamW): the update is then not along -d,
* the loss-based normalisations below when the returned lambda is used as-is as loss weights
  (Sener & Koltun's convention): see :func:`gradient_normalizers`,
* losses whose gradient was dropped as non-finite (see below), which get weight 0.

Numerics: the Gram matrix is accumulated in float64 (in chunks, without a float64 copy of the
full gradients, on the gradients' device, then one transfer to the host) and rescaled so that its
largest diagonal entry is 1 before solving. On random and adversarial cases the KKT residual
max_i(|d|^2 - <g_i, d>) is ~1e-16 * max_i |g_i|^2. Working from the Gram matrix limits it in two
cases, both harmless for descent: gradients that differ by less than ~1e-8 relative (the residual
can reach ~1e-8 * |g|^2 while <g_i, d> ~ |g|^2 > 0), and |d| below ~1e-8 * max_i |g_i|
(numerically Pareto-stationary: the direction of d is then noise).

Degenerate inputs (never raise, always return finite weights on the simplex):
* a zero gradient: its vertex gives d = 0 (Pareto-stationary), so it may get weight 1;
* identical / collinear / affinely dependent gradients (singular Gram matrix): the minimum lies on an
  edge or the KKT system is still solvable; ties between equally good weightings are broken
  deterministically, preferring the uniform weighting when it is optimal (identical gradients give
  (1/2, 1/2) or (1/3, 1/3, 1/3));
* a gradient with a NaN/inf entry (or an overflowing squared norm), or, in the loss-based
  normalisations, a non-finite loss: that gradient is dropped (weight 0) and the problem is solved
  on the remaining ones; if none remain, the uniform weights 1/n are returned.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

__all__ = ["NORMALIZATIONS", "gradient_normalizers", "min_norm_weights", "min_norm_weights_from_gram"]

# g_i is divided by n_i before solving:
#   "none":  n_i = 1
#   "l2":    n_i = |g_i|
#   "loss":  n_i = L_i            (L_i > 0 required)
#   "loss+": n_i = L_i * |g_i|    (L_i > 0 required)
NORMALIZATIONS = ("none", "l2", "loss", "loss+")

_CHUNK = 1 << 22  # elements per gradient per float64 Gram chunk
_KKT_TOL = 1e-15  # candidates within this KKT residual of the best count as ties (max diag = 1)
_IDENTICAL_TOL = 1e-12  # |g_i - g_j|^2 below which two gradients count as identical (max diag = 1)


# ----------------------------------------------------------------------------------------------
# Core solver on a (rescaled) Gram matrix given as nested Python floats (float64).
# ----------------------------------------------------------------------------------------------
def _kkt_residual(G: list[list[float]], lam: Sequence[float]) -> float:
    """max(0, max_i |d|^2 - <g_i, d>) for d = sum_i lam_i g_i: 0 iff lam (feasible) is optimal."""
    n = len(lam)
    Gl = [sum(G[i][j] * lam[j] for j in range(n)) for i in range(n)]  # <g_i, d>
    dd = sum(lam[i] * Gl[i] for i in range(n))  # |d|^2
    return max(0.0, max(dd - x for x in Gl))


def _edge(gii: float, gjj: float, gij: float) -> tuple[float, float]:
    """Weights (on i, on j) of the min-norm point of the segment [g_i, g_j], for a Gram matrix scaled to a
    largest diagonal of 1."""
    den = gii + gjj - 2.0 * gij  # |g_i - g_j|^2
    # g_i == g_j: every point is optimal. The rounding of the dot products leaves den ~1e-16 (not 0) for
    # identical gradients, which would otherwise pick an arbitrary end of the segment; below the threshold
    # (gradients equal to ~1e-6 of their norm) the norms of all points agree to ~1e-12.
    if not den > _IDENTICAL_TOL:
        return 0.5, 0.5
    t = min(1.0, max(0.0, (gjj - gij) / den))  # weight on i
    s = min(1.0, max(0.0, (gii - gij) / den))  # weight on j (= 1 - t in exact arithmetic)
    # the smaller weight is computed directly, not as 1 - (the larger): accurate for tiny weights
    return (t, 1.0 - t) if t <= s else (1.0 - s, s)


def _interior(G: list[list[float]]) -> list[float] | None:
    """Stationary point of lambda^T G lambda on the plane sum(lambda) = 1 (3 x 3 G), if feasible.

    KKT with only the equality constraint active: G lambda = mu 1, 1^T lambda = 1, solved as the
    bordered 4 x 4 system by LU with partial pivoting plus two steps of iterative refinement (far
    more accurate here than eliminating a vertex by differences g_i - g_r, which cancels). If the
    system is singular, G has a null direction within the plane and the minimum is also attained on
    the boundary, which the edge candidates cover; an ill-conditioned solve is harmless because the
    candidates are judged by their KKT residual.
    """
    K = torch.zeros(4, 4, dtype=torch.float64, device="cpu")
    K[:3, :3] = torch.tensor(G, dtype=torch.float64, device="cpu")
    K[:3, 3] = -1.0
    K[3, :3] = 1.0
    rhs = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64, device="cpu")
    try:
        x = torch.linalg.solve(K, rhs)
        for _ in range(2):
            x = x + torch.linalg.solve(K, rhs - K @ x)
    except RuntimeError:  # torch.linalg.LinAlgError: exactly singular
        return None
    lam = x[:3].tolist()
    if not all(math.isfinite(v) and v >= -1e-12 for v in lam):
        return None
    lam = [max(0.0, v) for v in lam]
    total = sum(lam)
    return [v / total for v in lam] if total > 0.0 else None


def _solve(G: list[list[float]]) -> list[float]:
    """Exact minimiser of lambda^T G lambda over the simplex, n = len(G) in {1, 2, 3}, finite PSD G."""
    n = len(G)
    if n == 1:
        return [1.0]
    scale = max(G[i][i] for i in range(n))
    if not scale > 0.0:  # all gradients are zero: every weighting gives d = 0
        return [1.0 / n] * n
    G = [[G[i][j] / scale for j in range(n)] for i in range(n)]
    if n == 2:
        return list(_edge(G[0][0], G[1][1], G[0][1]))

    # n == 3. Candidates in tie-break priority order; every candidate is feasible.
    cands: list[list[float]] = []
    interior = _interior(G)
    if interior is not None:
        cands.append(interior)
    cands.append([1.0 / 3.0] * 3)  # optimal e.g. for identical gradients
    for i, j in ((0, 1), (0, 2), (1, 2)):
        lam = [0.0, 0.0, 0.0]
        lam[i], lam[j] = _edge(G[i][i], G[j][j], G[i][j])
        cands.append(lam)
    # Select by KKT residual rather than by |d|^2: a feasible lambda with residual r has
    # |d|^2 - min|d|^2 <= 2 r, and the residual, linear in G, is computed to ~1e-16 while |d|^2
    # comparisons only resolve lambda to ~sqrt(1e-16). In exact arithmetic the optimal candidates
    # (at least one edge or the interior one) have residual 0.
    res = [_kkt_residual(G, lam) for lam in cands]
    best = min(res)
    for lam, r_ in zip(cands, res, strict=True):
        if r_ <= best + _KKT_TOL:
            return lam
    raise AssertionError("unreachable")  # pragma: no cover


def _solve_masked(G: list[list[float]], valid: list[bool]) -> list[float]:
    """Solve on the valid indices; weight 0 elsewhere; uniform if nothing is valid."""
    n = len(G)
    idx = [i for i in range(n) if valid[i]]
    if not idx:
        return [1.0 / n] * n
    sub = _solve([[G[i][j] for j in idx] for i in idx])
    out = [0.0] * n
    for k, i in enumerate(idx):
        out[i] = sub[k]
    return out


def _finite_mask(G: list[list[float]]) -> list[bool]:
    """Indices kept: finite diagonal first, then drop indices involved in a non-finite off-diagonal."""
    n = len(G)
    valid = [math.isfinite(G[i][i]) for i in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            if valid[i] and valid[j] and not math.isfinite(G[i][j]):
                valid[i] = valid[j] = False  # cannot tell which one is broken: drop both
    return valid


def _out_dtype(dtype: torch.dtype) -> torch.dtype:
    return torch.float64 if dtype == torch.float64 else torch.float32


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------
def min_norm_weights_from_gram(gram: Tensor) -> Tensor:
    """Exact MGDA weights from a Gram matrix.

    Args:
        gram: (n, n) Gram matrix G_ij = <g_i, g_j> of n in {2, 3} gradients (symmetric PSD; it is
            symmetrised, not otherwise validated). Non-finite entries: see the module docstring.

    Returns:
        (n,) weights lambda >= 0 with sum 1 minimising lambda^T G lambda, on gram's device, float64
        if gram is float64 else float32.
    """
    if not isinstance(gram, Tensor) or gram.dim() != 2 or gram.shape[0] != gram.shape[1]:
        raise ValueError(f"gram must be a square 2-D tensor, got {getattr(gram, 'shape', type(gram))}")
    n = gram.shape[0]
    if n not in (2, 3):
        raise ValueError(f"gram must be 2x2 or 3x3 (2 or 3 gradients), got {n}x{n}")
    if gram.is_complex():
        raise ValueError("gram must be real")
    G64 = gram.detach().to(dtype=torch.float64)
    G = ((G64 + G64.T) * 0.5).cpu().tolist()
    lam = _solve_masked(G, _finite_mask(G))
    return torch.tensor(lam, dtype=_out_dtype(gram.dtype), device=gram.device)


def _check_grads(grads: Sequence[Tensor]) -> list[Tensor]:
    """Validate and flatten: n in {2, 3} real tensors of one shape -> list of (P,) views."""
    if isinstance(grads, Tensor) and grads.dim() < 2:
        raise ValueError("grads must be a sequence of 2 or 3 tensors (or an (n, P) tensor)")
    try:
        n = len(grads)
    except TypeError:
        raise ValueError(f"grads must be a sequence of tensors, got {type(grads).__name__}") from None
    if n not in (2, 3):
        raise ValueError(f"grads must hold 2 or 3 gradients, got {n}")
    if not all(isinstance(g, Tensor) for g in grads):
        raise ValueError("grads must contain only torch.Tensor")
    shape = grads[0].shape
    for i, g in enumerate(grads):
        if g.shape != shape:
            raise ValueError(
                f"grads must all have the same shape: grads[0] {tuple(shape)}, grads[{i}] {tuple(g.shape)}"
            )
        if g.is_complex():
            raise ValueError("grads must be real tensors")
    if grads[0].numel() == 0:
        raise ValueError("grads must be non-empty tensors")
    return [g.detach().reshape(-1) for g in grads]


def _gram(flat: list[Tensor]) -> list[list[float]]:
    """(n, n) float64 Gram of (P,) vectors, chunked; one device->host transfer."""
    device = flat[0].device
    n, P = len(flat), flat[0].numel()
    G = torch.zeros(n, n, dtype=torch.float64, device=device)
    for s in range(0, P, _CHUNK):
        X = torch.stack([g[s : s + _CHUNK].to(device=device, dtype=torch.float64) for g in flat])  # (n, c)
        G += X @ X.T
    return G.cpu().tolist()


def _loss_values(losses, n: int) -> list[float]:
    if losses is None:
        raise ValueError("losses is required for normalize='loss' and 'loss+'")
    if isinstance(losses, Tensor):
        vals = losses.detach().reshape(-1).to(torch.float64).cpu().tolist()
    else:
        vals = [float(x.detach()) if isinstance(x, Tensor) else float(x) for x in losses]
    if len(vals) != n:
        raise ValueError(f"losses must have one value per gradient ({n}), got {len(vals)}")
    for v in vals:
        if math.isfinite(v) and v <= 0.0:
            raise ValueError(
                f"losses must be > 0 for loss-based normalisation, got {v} "
                "(shift the loss, e.g. use 1 - cos instead of -cos, or use normalize='l2')"
            )
    return vals


def _normalizers(G: list[list[float]], normalize: str, losses, eps: float) -> tuple[list[float], list[bool]]:
    """Normalisers n_i (1.0 where not applicable) and the validity mask, from the raw Gram matrix."""
    if normalize not in NORMALIZATIONS:
        raise ValueError(f"normalize must be one of {NORMALIZATIONS}, got {normalize!r}")
    n = len(G)
    valid = _finite_mask(G)
    norms = [math.sqrt(max(G[i][i], 0.0)) if valid[i] else 0.0 for i in range(n)]
    if normalize in ("loss", "loss+"):
        L = _loss_values(losses, n)
        valid = [v and math.isfinite(li) for v, li in zip(valid, L, strict=True)]
    if normalize == "none":
        return [1.0] * n, valid
    max_norm = max((norms[i] for i in range(n) if valid[i]), default=0.0)
    out = []
    for i in range(n):
        zero = norms[i] == 0.0 or norms[i] <= eps * max_norm  # (relatively) zero gradient
        if not valid[i]:
            out.append(1.0)
        elif normalize == "l2":
            out.append(1.0 if zero else norms[i])
        elif normalize == "loss":
            out.append(L[i])
        else:  # "loss+"
            out.append(L[i] if zero else L[i] * norms[i])
        if not (math.isfinite(out[-1]) and out[-1] > 0.0):  # under/overflow of L_i * |g_i|
            out[-1], valid[i] = 1.0, False
    return out, valid


def gradient_normalizers(
    grads: Sequence[Tensor], normalize: str = "none", losses=None, eps: float = 1e-12
) -> Tensor:
    """The n_i that :func:`min_norm_weights` divides g_i by, as an (n,) float64 CPU tensor.

    Recomputes the Gram matrix (one O(n^2 P) pass, like :func:`min_norm_weights`).

    "none": 1; "l2": |g_i|; "loss": L_i; "loss+": L_i * |g_i|. A (relatively) zero gradient
    (|g_i| <= eps * max_j |g_j|) is not divided by its norm (it stays zero); dropped (non-finite)
    gradients get 1.0. The returned lambda minimises |sum_i lambda_i g_i / n_i|; weighting the losses
    by lambda_i / n_i (then, optionally, renormalising to sum 1) steps along a positive multiple of
    that normalised min-norm direction d', so <g_i, d'> = n_i <g_i / n_i, d'> >= n_i |d'|^2 >= 0 and
    no loss increases to first order. Weighting the losses by lambda_i itself (Sener & Koltun's code)
    steps along sum_i lambda_i g_i, which carries no such guarantee.
    """
    flat = _check_grads(grads)
    nrm = _normalizers(_gram(flat), normalize, losses, eps)[0]
    return torch.tensor(nrm, dtype=torch.float64, device="cpu")


def min_norm_weights(
    grads: Sequence[Tensor], normalize: str = "none", losses=None, eps: float = 1e-12
) -> Tensor:
    """Exact MGDA (min-norm) convex weights for 2 or 3 gradients.

    Args:
        grads: 2 or 3 gradient tensors of one shape (flattened internally), or an (n, P) tensor.
            Any real dtype/device; the Gram matrix is computed in float64 on grads[0]'s device.
        normalize: "none" | "l2" | "loss" | "loss+": solve for g_i / n_i instead of g_i (see
            :func:`gradient_normalizers` for n_i and for how to keep the descent guarantee).
        losses: n loss values (floats or scalar tensors, must be > 0 where finite), required for
            "loss" and "loss+"; a non-finite loss drops its gradient.
        eps: relative threshold below which a gradient counts as zero for the norm-based modes.

    Returns:
        (n,) weights lambda >= 0, sum 1, minimising |sum_i lambda_i g_i / n_i|^2, on grads[0]'s device,
        float64 if grads are float64 else float32. With normalize="none", d = sum_i lambda_i g_i
        satisfies <g_i, d> >= |d|^2 for every non-dropped i (module docstring: what this implies).
    """
    flat = _check_grads(grads)
    if normalize not in NORMALIZATIONS:  # before the (possibly large) Gram computation
        raise ValueError(f"normalize must be one of {NORMALIZATIONS}, got {normalize!r}")
    G = _gram(flat)
    nrm, valid = _normalizers(G, normalize, losses, eps)
    n = len(G)
    Gn = [[G[i][j] / (nrm[i] * nrm[j]) for j in range(n)] for i in range(n)]
    lam = _solve_masked(Gn, valid)
    return torch.tensor(lam, dtype=_out_dtype(flat[0].dtype), device=flat[0].device)
