"""A bounding volume hierarchy: built with the surface area heuristic, traversed per wave.

The dense intersection test of ``geometry.py`` costs ``primitives x rays``;
a BVH makes it about ``log(primitives) x rays``. This module knows boxes, not
primitives: it is built from the primitives' bounding boxes, and traversal
asks a callback for the distances of (ray, primitive) pairs.

**Build** (NumPy, on the CPU, once per scene). Top-down, one tree level at a
time for all its nodes together: a node's primitives are split in two by the
plane that minimizes the surface area heuristic
(Goldsmith and Salmon 1987; MacDonald and Booth 1990),

    cost(split) = (S(L) |L| + S(R) |R|) / S(node),

the expected number of primitive tests below the node for a random ray that
hits it (``S`` the surface area of a box: a ray's chance to hit a convex body is
proportional to its surface). The candidate planes are the edges of 16 bins
of the centroids' range per axis (binned SAH, Wald 2007), evaluated by one
sweep of prefix and suffix boxes; a node of ``leaf_size`` primitives or fewer
is a leaf, a larger one is split at its cheapest plane.

**Traversal** (torch, any device). All rays of a wave walk the tree together,
breadth first: the state is a list of (ray, node) pairs; each step tests the
pairs' boxes (the slab test), drops the pairs that miss or lie beyond the
ray's nearest hit so far, tests the primitives of the leaves it reached and
replaces inner nodes by their two children. It ends after about the tree's
depth in steps, each a few batched operations over the pairs. Ties between
primitives at the same distance go to the lowest primitive id, as in the
dense search.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["BVH", "build_sah"]



BINS = 16                   # candidate split planes per axis and node


def _area(lo, hi):
    e = np.maximum(hi - lo, 0.0)
    return 2.0 * (e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0])


def _sah_splits(c, lo, hi, owner, k, cmin, cmax):
    """The best binned SAH split of each of ``k`` nodes at once.

    ``c, lo, hi (n, 3)``: centroids and boxes of the nodes' primitives, ``owner (n,)``
    their node (0 .. k-1). Returns per node the cost ``(k,)`` (the SAH sum without
    the node's own area; ``inf`` where every centroid falls in one bin), the axis
    and the last bin of the left side, and every primitive's bins ``(n, 3)``.
    """
    span = cmax - cmin
    scale = np.where(span > 0, BINS / np.where(span > 0, span, 1.0), 0.0)
    bins = np.clip(((c - cmin[owner]) * scale[owner]).astype(np.int64), 0, BINS - 1)
    cost = np.full((k, 3, BINS - 1), np.inf)
    for axis in range(3):
        key = owner * BINS + bins[:, axis]
        cnt = np.bincount(key, minlength=k * BINS).reshape(k, BINS)
        blo = np.full((k * BINS, 3), np.inf)
        bhi = np.full((k * BINS, 3), -np.inf)
        srt = np.argsort(key, kind="stable")            # bins' boxes: reduce over sorted runs
        ks = key[srt]
        first = np.flatnonzero(np.r_[True, ks[1:] != ks[:-1]])
        blo[ks[first]] = np.minimum.reduceat(lo[srt], first, 0)
        bhi[ks[first]] = np.maximum.reduceat(hi[srt], first, 0)
        blo, bhi = blo.reshape(k, BINS, 3), bhi.reshape(k, BINS, 3)
        # Sweep: left = bins 0 .. i, right = bins i + 1 .. BINS - 1.
        l_n = np.cumsum(cnt, 1)[:, :-1]
        r_n = np.cumsum(cnt[:, ::-1], 1)[:, ::-1][:, 1:]
        l_a = _area(np.minimum.accumulate(blo, 1), np.maximum.accumulate(bhi, 1))[:, :-1]
        r_a = _area(np.minimum.accumulate(blo[:, ::-1], 1)[:, ::-1],
                    np.maximum.accumulate(bhi[:, ::-1], 1)[:, ::-1])[:, 1:]
        with np.errstate(invalid="ignore"):
            c_ax = np.where((l_n > 0) & (r_n > 0), l_a * l_n + r_a * r_n, np.inf)
        cost[:, axis] = c_ax
    flat = cost.reshape(k, -1)
    best = flat.argmin(1)
    return flat[np.arange(k), best], best // (BINS - 1), best % (BINS - 1), bins


def build_sah(lo: np.ndarray, hi: np.ndarray, leaf_size: int = 4):
    """Build the tree over primitive boxes ``lo, hi (P, 3)`` (float64), level by level.

    All nodes of a level are split at once (binned SAH, ``BINS`` planes per axis);
    a node whose centroids coincide is halved in index order. Returns NumPy
    arrays: ``node_lo, node_hi (M, 3)``; ``child (M,)`` the first child's index
    (the second is ``child + 1``; ``-1`` for a leaf); ``start, count (M,)`` a
    leaf's range in ``order``; ``order (P,)`` primitive ids.
    """
    p = lo.shape[0]
    cen = 0.5 * (lo + hi)
    order = np.arange(p)
    m = max(2 * p - 1, 1)
    node_lo, node_hi = np.zeros((m, 3)), np.zeros((m, 3))
    child = np.full(m, -1, dtype=np.int64)
    start, count = np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64)
    count[0] = p
    used = 1
    active = np.array([0])
    while active.size:
        k = active.size
        st, cn = start[active], count[active]
        seg = np.cumsum(cn) - cn                   # each node's first row below
        pos = np.repeat(st - seg, cn) + np.arange(cn.sum())     # rows in ``order``
        pid = order[pos]
        owner = np.repeat(np.arange(k), cn)
        node_lo[active] = np.minimum.reduceat(lo[pid], seg, 0)
        node_hi[active] = np.maximum.reduceat(hi[pid], seg, 0)
        split = cn > leaf_size              # small nodes are leaves: testing all is cheap
        if not split.any():
            break
        # SAH planes for the nodes that split, their primitives renumbered among them.
        mine = split[owner]
        sub = np.cumsum(split) - 1
        o2, p2, k2 = sub[owner[mine]], pid[mine], int(split.sum())
        cn2 = cn[split]
        seg2 = np.cumsum(cn2) - cn2
        cmin = np.minimum.reduceat(cen[p2], seg2, 0)
        cmax = np.maximum.reduceat(cen[p2], seg2, 0)
        cost, axis, last, bins = _sah_splits(cen[p2], lo[p2], hi[p2], o2, k2, cmin, cmax)
        # Side of each primitive: its bin on the node's axis, or (no usable split:
        # every centroid in one bin) the second half in index order.
        local = np.arange(p2.size) - seg2[o2]
        side = np.where(~np.isfinite(cost)[o2], local >= cn2[o2] // 2,
                        bins[np.arange(p2.size), axis[o2]] > last[o2])
        moved = np.argsort(o2 * 2 + side, kind="stable")
        order[pos[mine]] = p2[moved]                  # stable partition inside each split node
        n_left_s = np.bincount(o2[~side], minlength=k2)
        n_left = np.zeros(k, dtype=np.int64)
        n_left[split] = n_left_s
        parents = active[split]
        kids = used + 2 * np.arange(parents.size)
        used += 2 * parents.size
        child[parents] = kids
        start[kids], count[kids] = start[parents], n_left[split]
        start[kids + 1] = start[parents] + n_left[split]
        count[kids + 1] = count[parents] - n_left[split]
        active = np.stack([kids, kids + 1], 1).reshape(-1)
    return (node_lo[:used], node_hi[:used], child[:used], start[:used], count[:used], order)


class BVH:
    """A SAH tree over ``P`` primitive boxes ``lo, hi (P, 3)`` (tensors), on their device."""

    def __init__(self, lo: torch.Tensor, hi: torch.Tensor, leaf_size: int = 4):
        dev, dt = lo.device, lo.dtype
        node_lo, node_hi, child, start, count, order = build_sah(
            lo.detach().double().cpu().numpy(), hi.detach().double().cpu().numpy(), leaf_size)
        # Boxes widened by a few float32 ulps: a ray grazing a box face must still enter it.
        pad = 1e-6 * np.maximum(np.abs(node_lo), np.abs(node_hi)).max(1, keepdims=True)
        self.node_lo = torch.tensor(node_lo - pad, dtype=dt, device=dev)
        self.node_hi = torch.tensor(node_hi + pad, dtype=dt, device=dev)
        self.child = torch.tensor(child, dtype=torch.long, device=dev)
        self.start = torch.tensor(start, dtype=torch.long, device=dev)
        self.count = torch.tensor(count, dtype=torch.long, device=dev)
        self.order = torch.tensor(order, dtype=torch.long, device=dev)
        self.leaf_size = int(count[child < 0].max()) if len(count) else 0
        self.num_nodes = len(child)

    def _boxes(self, o, inv_d, ray, node):
        """Entry and exit distances ``(K,)`` of rays ``ray`` into the boxes of ``node``."""
        oo, ii = o[ray], inv_d[ray]
        t1 = (self.node_lo[node] - oo) * ii
        t2 = (self.node_hi[node] - oo) * ii
        near = torch.minimum(t1, t2).nan_to_num(nan=-torch.inf).amax(-1)
        far = torch.maximum(t1, t2).nan_to_num(nan=torch.inf).amin(-1)
        return near, far

    def _leaf_pairs(self, ray, node):
        """(ray, primitive) pairs ``(K',)`` for every primitive of the leaves ``node``."""
        cnt = self.count[node]
        rep = torch.repeat_interleave(torch.arange(ray.numel(), device=ray.device), cnt)
        first = torch.cumsum(cnt, 0) - cnt
        offset = torch.arange(rep.numel(), device=ray.device) - first[rep]
        return ray[rep], self.order[self.start[node][rep] + offset]

    def traverse(self, o, d, t_max, pair_t, any_hit: bool = False):
        """Walk the tree with rays ``o + t d`` (``o, d (N, 3)``), ``0 < t < t_max (N,)``.

        ``pair_t(ray (K,), prim (K,)) -> t (K,)`` gives the hit distance of each
        pair (``inf`` on a miss). Returns the nearest ``t (N,)`` (``inf``: none
        below ``t_max``) and its primitive ``(N,)`` (``-1``: none), or with
        ``any_hit`` only whether there is a hit ``(N,)`` bool (rays stop at their first).
        """
        n = o.shape[0]
        dev = o.device
        with torch.no_grad():
            inv_d = 1.0 / d
            best = t_max.clone()
            found = torch.zeros(n, dtype=torch.bool, device=dev)
            hit_ray, hit_t, hit_prim = [], [], []
            ray = torch.arange(n, device=dev)
            node = torch.zeros(n, dtype=torch.long, device=dev)
            while ray.numel():
                near, far = self._boxes(o, inv_d, ray, node)
                keep = (near <= far) & (far > 0) & (near < best[ray])
                if any_hit:
                    keep &= ~found[ray]
                ray, node = ray[keep], node[keep]
                leaf = self.child[node] < 0
                if bool(leaf.any()):
                    r, prim = self._leaf_pairs(ray[leaf], node[leaf])
                    t = pair_t(r, prim)
                    ok = t < best[r]
                    r, t, prim = r[ok], t[ok], prim[ok]
                    if any_hit:
                        found[r] = True
                    else:
                        best.scatter_reduce_(0, r, t, "amin")
                        hit_ray.append(r)
                        hit_t.append(t)
                        hit_prim.append(prim)
                inner = ~leaf
                ray, node = ray[inner], node[inner]
                ray = torch.cat([ray, ray])
                node = torch.cat([self.child[node], self.child[node] + 1])
            if any_hit:
                return found
            prim = torch.full((n,), -1, dtype=torch.long, device=dev)
            if hit_ray:
                r, t, pr = torch.cat(hit_ray), torch.cat(hit_t), torch.cat(hit_prim)
                at_best = t == best[r]                   # the nearest; ties to the lowest id
                big = torch.full((n,), torch.iinfo(torch.long).max, dtype=torch.long, device=dev)
                big.scatter_reduce_(0, r[at_best], pr[at_best], "amin")
                prim = torch.where(big < torch.iinfo(torch.long).max, big, prim)
            t = torch.where(prim >= 0, best, torch.full_like(best, torch.inf))
            return t, prim
