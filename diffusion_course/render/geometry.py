"""Ray-primitive intersection for all rays against all primitives at once.

Two primitive kinds cover every shape the scene files offer:

* **planar** primitives: parallelograms ``q + a e1 + b e2`` with ``a, b in
  [0, 1]`` (rectangles, the faces of boxes) and triangles (``a, b >= 0,
  a + b <= 1``), stored together with a per-primitive triangle flag;
* **spheres** ``|x - c| = r``.

Primitive ids are global: planar primitives first, then spheres. A flipped
primitive has its normal reversed (so a closed sphere can face inwards).
The six faces of a box (a ``cube`` shape) stay planar primitives for
everything else, but are intersected together by one slab test, which costs
about what two rectangles cost; the face hit is read off the local hit point.
Intersection is a dense ``(primitives, rays)`` computation: the scenes of the
course hold tens of primitives, where brute force in a few tensor operations
beats an acceleration structure driven from Python. Beyond
``BVH_MIN_PRIMITIVES`` free planar primitives (a triangle mesh) those go to a
BVH (``bvh.py``) and the dense test keeps the boxes and spheres. Rays run along the long,
innermost axis, so torch vectorizes along them and the reductions over
primitives (nearest hit, any hit) are row-wise minima.

Ray origins are offset off the surface by the caller (:func:`offset_origin`),
so intersection keeps only ``t > 0``. The offset is relative, in the spirit of
Mitsuba's ``RayEpsilon * (1 + max|p|)`` but with the ``1`` replaced by the
scene's extent (:attr:`Geometry.extent`, its largest coordinate in magnitude):
the rounding error of a hit point grows with the magnitude of the coordinates
that produced it, so an offset proportional to both is right at every scale,
and a scene scaled by any factor renders the same image (tested from 1e-6 to
1e6). Not about materials or lights.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .bvh import BVH
from .sampling import dot, norm, square_to_triangle, square_to_uniform_sphere, take

__all__ = ["Geometry", "offset_origin", "shadow_ray", "RAY_EPSILON", "BVH_MIN_PRIMITIVES"]

# Relative offset of spawned ray origins along the geometric normal: large
# enough to leave the float32 rounding shell of the surface (about 1e-7 times
# the coordinates' magnitude), small enough to stay invisible (no light leaks
# at the creases of the boxes).
RAY_EPSILON = 1e-4

# Beyond this many free planar primitives a BVH beats the dense search (measured
# with path_mis on triangle meshes, benchmarks/render_scaling.md: dense 1.1x faster
# at 100 triangles, the BVH 9x faster at 1,000; the crossover is near 150).
BVH_MIN_PRIMITIVES = 128


def offset_origin(p: torch.Tensor, ng: torch.Tensor, d: torch.Tensor,
                  extent: float = 1.0) -> torch.Tensor:
    """Move ``p`` (on a surface with normal ``ng``) off the surface, to ``d``'s side.

    ``p, ng, d``: ``(N, 3)``. The offset ``RAY_EPSILON * (extent + max|p|)``
    scales with the point's and the scene's magnitude (``extent``: the scene's
    :attr:`Geometry.extent`), so it beats float32 rounding anywhere in a scene
    of any size (avoids self-intersection "acne"). ``extent = 1`` is Mitsuba's
    absolute-plus-relative offset, right for scenes of unit size.
    """
    side = torch.where(dot(d, ng) >= 0, 1.0, -1.0).to(p.dtype)
    scale = RAY_EPSILON * (extent + p.abs().amax(-1))
    return p + (side * scale)[:, None] * ng


def shadow_ray(p, ng, y, ny, wi, dist, unbounded: bool = True, extent: float = 1.0):
    """A visibility ray from ``p`` (normal ``ng``) to ``y`` (normal ``ny``, zero for points).

    Both ends are offset off their surfaces (:func:`offset_origin`, with the
    scene's ``extent``), and the distance is measured between the offset ends,
    so the target surface itself never counts as an occluder. Rows with
    ``dist = inf`` (the sun) shoot along ``wi`` without limit;
    ``unbounded=False`` says there are none (no sun in the scene).
    All ``(N, 3)`` / ``(N,)``; returns origin, unit direction, ``t_max``.
    """
    o = offset_origin(p, ng, wi, extent)
    if not unbounded:
        v = offset_origin(y, ny, -wi, extent) - o
        length = norm(v)
        return o, v / length.clamp_min(1e-30)[:, None], length * (1.0 - 1e-5)
    finite = torch.isfinite(dist)
    target = offset_origin(torch.where(finite[:, None], y, p), ny, -wi, extent)
    v = target - o
    length = norm(v)
    d = torch.where(finite[:, None], v / length.clamp_min(1e-30)[:, None], wi)
    # 1e-5 relative: a float32 hit on the target's plane may land slightly short.
    return o, d, torch.where(finite, length * (1.0 - 1e-5), torch.inf)


@dataclass
class Geometry:
    """Packed primitives. Shapes: ``P`` planar, ``S`` spheres.

    Attributes:
        origin, e1, e2: ``(P, 3)`` parallelogram / triangle corner and edges.
        is_triangle: ``(P,)`` bool.
        planar_normal: ``(P, 3)`` unit normal ``e1 x e2 / |e1 x e2|``, negated if flipped.
        center: ``(S, 3)``, radius: ``(S,)``, sphere_flip: ``(S,)`` bool.
        box_to_local: ``(B, 3, 4)`` affine maps from world space to ``[-1, 1]^3`` for the
            boxes (cubes) among the planar primitives, and box_faces: ``(B, 6)`` the ids of
            their faces at local ``x = -1, +1, y = -1, +1, z = -1, +1`` (or None: no boxes).
            A box's six faces are intersected together by one slab test.
        accel: ``"dense"`` tests every ray against every primitive; ``"bvh"`` puts the
            planar primitives that are not faces of boxes in a :class:`~.bvh.BVH`
            (boxes and spheres stay dense); ``"auto"`` (default) does so beyond
            ``BVH_MIN_PRIMITIVES`` of them. Both find the same hits: the distance to
            a planar primitive is recomputed for the one found, by one formula.
        extent: the scene's largest coordinate in magnitude (over every primitive's
            bounding box), the length scale of ray offsets (:func:`offset_origin`);
            computed from the primitives when not given.
    """

    origin: torch.Tensor
    e1: torch.Tensor
    e2: torch.Tensor
    is_triangle: torch.Tensor
    planar_normal: torch.Tensor
    center: torch.Tensor
    radius: torch.Tensor
    sphere_flip: torch.Tensor
    box_to_local: torch.Tensor | None = None
    box_faces: torch.Tensor | None = None
    extent: float | None = None
    accel: str = "auto"

    def __post_init__(self):
        if self.extent is None:
            self.extent = self._extent()
        n = torch.linalg.cross(self.e1, self.e2)
        self._unit_n = n / n.norm(dim=-1, keepdim=True).clamp_min(1e-30)
        # Dual vectors g1, g2: for p in the plane, p - q = a e1 + b e2 with
        # a = (p - q).g1 and b = (p - q).g2; g1 = (e2 x n) / (e1 . (e2 x n)).
        c1 = torch.linalg.cross(self.e2, self._unit_n)
        c2 = torch.linalg.cross(self._unit_n, self.e1)
        g1 = c1 / dot(self.e1, c1)[:, None]
        g2 = c2 / dot(self.e2, c2)[:, None]
        # Six small matrices so that matmuls project every ray on every plane,
        # each result a contiguous (P, N) block (primitives by rays: the long
        # axis innermost, where torch's CPU loops vectorize, and the reductions
        # over primitives run along rows): [n | g1 | g2] . (o - q) with o in
        # homogeneous coordinates (the offset folded into the product), and
        # -n . d, g1 . d, g2 . d.
        def homog(vec):
            return torch.cat([vec, -dot(self.origin, vec)[:, None]], 1).contiguous()   # (P, 4)
        dev = self.origin.device
        # Faces of boxes leave the one-by-one test: rows of the dense search are
        # the other planar primitives, then one per box, then the spheres.
        free = torch.ones(self.num_planar, dtype=torch.bool, device=dev)
        self._num_boxes = 0 if self.box_faces is None else self.box_faces.shape[0]
        if self._num_boxes:
            free[self.box_faces.reshape(-1)] = False
            self._box_o = self.box_to_local.reshape(-1, 4).contiguous()               # (3B, 4)
            self._box_d = self.box_to_local[:, :, :3].reshape(-1, 3).contiguous()     # (3B, 3)
        rows = free.nonzero().squeeze(1)
        self._num_free = rows.numel()
        self._o_n, self._o_a, self._o_b = (homog(v)[rows] for v in (self._unit_n, g1, g2))
        self._d_n, self._d_a, self._d_b = (v[rows].contiguous() for v in (-self._unit_n, g1, g2))
        self._has_tri = bool(self.is_triangle[rows].any())
        self._tri = self.is_triangle[rows].to(self.origin.dtype)[:, None]     # (F, 1)
        self._free_rows = rows
        # Many free planar primitives (a mesh): they leave the dense search for a BVH.
        if self.accel not in ("auto", "dense", "bvh"):
            raise ValueError(f"accel: expected 'auto', 'dense' or 'bvh', got {self.accel!r}")
        self._bvh = None
        if rows.numel() and (self.accel == "bvh" or (self.accel == "auto"
                                                      and rows.numel() > BVH_MIN_PRIMITIVES)):
            q, a, b = self.origin[rows], self.e1[rows], self.e2[rows]
            far = torch.where(self.is_triangle[rows][:, None], q, q + a + b)   # a triangle has 3
            pts = torch.stack([q, q + a, q + b, far])
            self._bvh = BVH(pts.amin(0), pts.amax(0))
            self._num_free = 0
            rows = rows[:0]
        # Primitive id of each search row (-1 for box rows: their face is found later).
        self._row_prim = torch.cat([rows, torch.full((self._num_boxes,), -1, device=dev),
                                    torch.arange(self.num_spheres, device=dev) + self.num_planar])
        self._first = torch.arange(self._row_prim.numel(), dtype=torch.int32, device=dev)[:, None]
        self._kernels = None          # the dense searches, compiled (:meth:`compile`)
        self.areas = torch.cat([
            torch.linalg.cross(self.e1, self.e2).norm(dim=-1) * torch.where(
                self.is_triangle, 0.5, 1.0).to(self.origin.dtype),
            4.0 * torch.pi * self.radius ** 2])

    def _extent(self) -> float:
        """Largest coordinate magnitude over the primitives' corners and spheres' boxes."""
        parts = [torch.zeros(1, dtype=self.origin.dtype, device=self.origin.device)]
        if self.num_planar:
            q = self.origin
            parts.append(torch.cat([q, q + self.e1, q + self.e2, q + self.e1 + self.e2]).abs().reshape(-1))
        if self.num_spheres:
            parts.append((self.center.abs() + self.radius[:, None]).reshape(-1))
        m = float(torch.cat(parts).max())
        return m if m > 0 else 1.0

    @property
    def num_planar(self) -> int:
        return self.origin.shape[0]

    @property
    def num_spheres(self) -> int:
        return self.center.shape[0]

    @property
    def num_primitives(self) -> int:
        return self.num_planar + self.num_spheres

    # -- intersection ------------------------------------------------------
    def _planar_t(self, o, d):
        """Hit distances ``(F, N)`` (``inf`` for a miss) against the planar primitives
        that are not faces of boxes."""
        t, hit = self._planar_hits(o, d)
        return torch.where(hit, t, torch.inf)

    @staticmethod
    def _affine(m, x):
        """``m @ x`` for ``m (R, K)``, ``x (K, N)``, ``K`` of 3 or 4. Inside a compiled kernel
        as a sum of ``K`` products, which fuses into the kernel's loop (a matrix product is a
        library call there, one more pass over memory); eagerly, one matrix product."""
        if torch.compiler.is_compiling():
            acc = m[:, 0:1] * x[0]
            for k in range(1, m.shape[1]):
                acc = acc + m[:, k:k + 1] * x[k]
            return acc
        return torch.mm(m, x)

    def _planar_hits(self, o, d):
        """Plane distances ``t (F, N)`` and whether each is a hit (inside, ``t > 0``)."""
        oh = torch.cat([o.T, torch.ones_like(o[:, 0])[None]], 0)    # (4, N)
        dt = d.T                                                     # (3, N)
        aff = self._affine
        t = aff(self._o_n, oh).div_(aff(self._d_n, dt))  # plane: n.(o + t d - q) = 0
        a = aff(self._o_a, oh).addcmul_(t, aff(self._d_a, dt))
        b = aff(self._o_b, oh).addcmul_(t, aff(self._d_b, dt))
        # Inside test: a, b >= 0 and (a + b <= 1 for triangles, a <= 1 and b <= 1
        # for parallelograms); NaN from rays parallel to a plane fails every test.
        if self._has_tri:
            inside = (a >= 0) & (b >= 0) & (b <= 1) & (torch.addcmul(a, b, self._tri) <= 1)
        else:
            # 0 <= a <= 1 exactly when a - a^2 >= 0 (rounding keeps the sign:
            # fl(a^2) <= a on [0, 1], > a above 1): two in-place updates and one
            # comparison instead of four comparisons.
            a.addcmul_(a, a, value=-1.0)
            b.addcmul_(b, b, value=-1.0)
            inside = torch.minimum(a, b) >= 0
        return t, inside & (t > 0)

    def _sphere_t(self, o, d):
        """Hit distances ``(S, N)`` against the spheres (nearest positive root)."""
        c = self.center
        oc = [o[:, k][None] - c[:, k][:, None] for k in range(3)]       # (S, N) each
        b = oc[0] * d[:, 0] + oc[1] * d[:, 1] + oc[2] * d[:, 2]
        cc = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - (self.radius ** 2)[:, None]
        disc = b * b - cc
        root = torch.sqrt(torch.clamp(disc, min=0.0))
        t0, t1 = -b - root, -b + root
        t = torch.where(t0 > 0, t0, t1)
        return torch.where((disc >= 0) & (t > 0), t, torch.inf)

    def _sphere_hit_t(self, o, d, si):
        """:meth:`_sphere_t` for one sphere per ray, ``si (N,)``: the same operations in
        the same order, so the same distances ``(N,)`` bit for bit."""
        oc = [o[:, k] - take(self.center[:, k], si) for k in range(3)]
        b = oc[0] * d[:, 0] + oc[1] * d[:, 1] + oc[2] * d[:, 2]
        cc = oc[0] * oc[0] + oc[1] * oc[1] + oc[2] * oc[2] - take(self.radius ** 2, si)
        disc = b * b - cc
        root = torch.sqrt(torch.clamp(disc, min=0.0))
        t0, t1 = -b - root, -b + root
        return torch.where(t0 > 0, t0, t1)

    def _box_local(self, o, d):
        """Ray origins and directions in every box's frame: two ``(B, 3, N)``."""
        oh = torch.cat([o.T, torch.ones_like(o[:, 0])[None]], 0)
        b = self._num_boxes
        return self._affine(self._box_o, oh).view(b, 3, -1), self._affine(self._box_d, d.T).view(b, 3, -1)

    def _box_t(self, ol, dl):
        """Hit distances ``(B, N)`` against the boxes, given the rays in their frames
        (:meth:`_box_local`): the slab test (Kay and Kajiya 1986).

        Per axis the ray is between the planes ``x = -1`` and ``x = +1`` for ``t``
        in ``[min(t1, t2), max(t1, t2)]``; it is inside the box on the
        intersection of the three intervals, ``[near, far]``. The surface is
        crossed at ``near`` (entering) or, from inside, at ``far``.
        """
        inv = 1.0 / dl                   # +-inf on a slab the ray runs parallel to
        t1 = (-1.0 - ol) * inv
        t2 = (1.0 - ol) * inv
        near = torch.minimum(t1, t2).amax(1)
        far = torch.maximum(t1, t2).amin(1)
        t = torch.where(near > 0, near, far)
        return torch.where((near <= far) & (t > 0), t, torch.inf)

    def _box_face(self, ol, dl, t, box):
        """The face ``(N,)`` hit at distance ``t (N,)`` of box ``box (N,)``: its largest
        local coordinate in magnitude names the axis, the coordinate's sign the side."""
        pl = ol + t * dl                                           # (B, 3, N)
        pl = pl.gather(0, box.view(1, 1, -1).expand(1, 3, -1))[0]  # (3, N): the chosen box
        ax = pl.abs()
        axis = torch.where((ax[0] >= ax[1]) & (ax[0] >= ax[2]), 0, torch.where(ax[1] >= ax[2], 1, 2))
        side = (pl.gather(0, axis[None])[0] > 0).long()
        return take(self.box_faces.reshape(-1), box * 6 + axis * 2 + side)

    def _all_t(self, o, d, spheres):
        """Hit distances ``(rows, N)`` against every search row (``inf``: a miss), and the
        rays in the boxes' frames (None without boxes)."""
        parts, local = [], None
        if self._num_free:
            parts.append(self._planar_t(o, d))
        if self._num_boxes:
            local = self._box_local(o, d)
            parts.append(self._box_t(*local))
        if spheres and self.num_spheres:
            parts.append(self._sphere_t(o, d))
        return (parts[0] if len(parts) == 1 else torch.cat(parts, 0)), local

    def _pair_t(self, o, d, ray, j):
        """Hit distances ``(K,)`` of rays ``ray (K,)`` against free planar primitives
        ``j (K,)`` (indices among them; ``inf`` for a miss): the dense test, pair by pair."""
        oo, dd = o[ray], d[ray]

        def aff(m):                                           # m . (o, 1) per pair
            m = m[j]
            return dot(oo, m[:, :3]) + m[:, 3]
        t = aff(self._o_n) / dot(dd, self._d_n[j])
        a = aff(self._o_a) + t * dot(dd, self._d_a[j])
        b = aff(self._o_b) + t * dot(dd, self._d_b[j])
        tri = self._tri[j, 0] > 0
        inside = (a >= 0) & (b >= 0) & torch.where(tri, a + b <= 1, (a <= 1) & (b <= 1))
        return torch.where(inside & (t > 0), t, torch.inf)

    def _dense_nearest(self, o, d, spheres):
        """Nearest hit ``(t, prim)`` among the dense search rows (all but a BVH's)."""
        t_all, local = self._all_t(o, d, spheres)
        t = t_all.amin(0)
        # The first row at the nearest distance (a min over rows is several
        # times cheaper than a min with indices on CPU), then its primitive.
        row = torch.where(t_all == t, self._first[:t_all.shape[0]], t_all.shape[0]).amin(0).long()
        prim = take(self._row_prim, row.clamp(max=t_all.shape[0] - 1))
        if self._num_boxes:
            box = row - self._num_free
            in_box = (box >= 0) & (box < self._num_boxes)
            face = self._box_face(*local, torch.where(in_box, t, 0.0), box.clamp(0, self._num_boxes - 1))
            prim = torch.where(in_box, face, prim)
        return t, prim

    def _dense_blocked(self, o, d, dist, spheres):
        """Whether a dense search row blocks ``o + t d`` before ``dist``: ``(N,)`` bool."""
        return self._all_t(o, d, spheres)[0].amin(0) < dist

    def compile(self, enable: bool = True) -> "Geometry":
        """Run the dense searches (nearest hit, any hit) as ``torch.compile`` kernels.

        Each search is a chain of elementwise operations and reductions over
        ``(rows, N)`` blocks; compiled, the chain runs as a few fused loops instead
        of one pass over memory per operation (about 3x faster on the CPU). Shapes
        are dynamic, so the shrinking batches of a wavefront reuse one kernel. The
        first call compiles (tens of seconds; cached on disk across processes);
        the hits are the same as eager (tested). ``enable=False`` goes back to eager.
        Returns ``self``.
        """
        self._kernels = None
        if enable:
            self._kernels = (torch.compile(self._dense_nearest, dynamic=True),
                             torch.compile(self._dense_blocked, dynamic=True))
        return self

    def _has_dense(self, spheres):
        return bool(self._num_free or self._num_boxes or (spheres and self.num_spheres))

    def intersect(self, o: torch.Tensor, d: torch.Tensor, spheres: bool = True):
        """Nearest hit of rays ``o + t d`` (``d`` unit). ``o, d``: ``(N, 3)``.

        Returns ``t`` ``(N,)`` (``inf`` on a miss) and ``prim`` ``(N,)`` long
        (``-1`` on a miss). ``spheres=False`` skips the sphere test (scenes without spheres).
        ``t`` is differentiable in ``o`` and ``d`` when they require gradients.
        """
        with torch.no_grad():       # the search: which primitive (a discrete choice)
            t = torch.full(o.shape[:1], torch.inf, dtype=o.dtype, device=o.device)
            prim = torch.full_like(t, -1, dtype=torch.long)
            if self._has_dense(spheres):
                nearest = self._dense_nearest if self._kernels is None else self._kernels[0]
                t, prim = nearest(o, d, spheres)
            if self._bvh is not None:
                tb, jb = self._bvh.traverse(o, d, torch.full_like(t, torch.inf),
                                            lambda r, j: self._pair_t(o, d, r, j))
                better = tb <= t      # ties to the free rows, which come first in the dense search
                t = torch.where(better, tb, t)
                prim = torch.where(better, take(self._free_rows, jb.clamp(min=0)), prim)
            hit = torch.isfinite(t)
            prim = torch.where(hit, prim, -1)
            if self._kernels is not None and spheres and self.num_spheres:
                # A compiled kernel may round a sphere's root differently (contracted
                # multiply-adds): its distance is recomputed by the eager formula.
                sph = hit & (prim >= self.num_planar)
                t = torch.where(sph, self._sphere_hit_t(o, d, (prim - self.num_planar).clamp(
                    0, self.num_spheres - 1)), t)
            if self.num_planar:
                # The distance to a planar primitive (a box's face too), recomputed by one
                # formula whichever search found it and however it was compiled (so all
                # give bitwise-equal images).
                planar = hit & (prim < self.num_planar)
                t = torch.where(planar, self._planar_distance(o, d, prim.clamp(min=0)), t)
        if torch.is_grad_enabled() and (o.requires_grad or d.requires_grad):
            t = torch.where(hit, self._distance(o, d, prim.clamp(min=0), t, spheres), t)
        return t, prim

    def _planar_distance(self, o, d, prim):
        """Distance ``(N,)`` along ``o + t d`` to the plane of planar primitive ``prim (N,)``."""
        pl = prim.clamp(max=max(self.num_planar - 1, 0))
        n, q = take(self._unit_n, pl), take(self.origin, pl)
        den = dot(d, n)
        return dot(q - o, n) / torch.where(den != 0, den, torch.ones_like(den))

    def _distance(self, o, d, prim, t_found, spheres):
        """The hit distance ``(N,)`` to the chosen primitives, recomputed differentiably
        (the dense search runs without gradients; masked entries there would give NaN)."""
        t = t_found
        if self.num_planar:
            pl = prim.clamp(max=self.num_planar - 1)
            n, q = take(self._unit_n, pl), take(self.origin, pl)
            den = dot(d, n)
            den = torch.where(den != 0, den, torch.ones_like(den))
            t = torch.where(prim < self.num_planar, dot(q - o, n) / den, t)
        if spheres and self.num_spheres:
            si = (prim - self.num_planar).clamp(0, self.num_spheres - 1)
            oc = o - take(self.center, si)
            b = dot(oc, d)
            disc = (b * b - dot(oc, oc) + take(self.radius, si) ** 2).clamp_min(1e-30)
            root = torch.sqrt(disc)
            t0, t1 = -b - root, -b + root
            ts = torch.where((t0 - t_found).abs() <= (t1 - t_found).abs(), t0, t1)
            t = torch.where(prim >= self.num_planar, ts, t)
        return t

    def occluded(self, o: torch.Tensor, d: torch.Tensor, dist: torch.Tensor,
                 spheres: bool = True) -> torch.Tensor:
        """Whether anything lies on the segment ``o + t d``, ``0 < t < dist``: ``(N,)`` bool.

        An any-hit query: the nearest distance against ``dist``, no primitive index.
        """
        with torch.no_grad():
            blocked = torch.zeros(o.shape[0], dtype=torch.bool, device=o.device)
            if self._has_dense(spheres):
                blocked = (self._dense_blocked if self._kernels is None
                           else self._kernels[1])(o, d, dist, spheres)
            if self._bvh is not None:
                blocked = blocked | self._bvh.traverse(o, d, dist, lambda r, j: self._pair_t(o, d, r, j),
                                                       any_hit=True)
            return blocked

    # -- surface records ---------------------------------------------------
    def normal(self, p: torch.Tensor, prim: torch.Tensor, spheres: bool = True) -> torch.Tensor:
        """Geometric unit normal ``(N, 3)`` at points ``p`` ``(N, 3)`` on primitives ``prim`` ``(N,)``."""
        pl = prim.clamp(max=max(self.num_planar - 1, 0))
        n = take(self.planar_normal, pl) if self.num_planar else torch.zeros_like(p)
        if spheres and self.num_spheres:
            si = (prim - self.num_planar).clamp(0, self.num_spheres - 1)
            ns = p - take(self.center, si)
            # Normalize by the actual length, not the radius: p carries rounding
            # error, and a non-unit normal would skew every frame built on it.
            ns = ns / norm(ns)[:, None]
            ns = torch.where(take(self.sphere_flip, si)[:, None], -ns, ns)
            n = torch.where((prim >= self.num_planar)[:, None], ns, n)
        return n

    def sample_point(self, prim: torch.Tensor, u: torch.Tensor, spheres: bool = True,
                     planar: bool = True):
        """Uniform-by-area point on each primitive. ``prim (N,)``, ``u (N, 2)``.

        Returns the point ``(N, 3)`` and its normal ``(N, 3)``; the density is
        ``1 / self.areas[prim]``. ``spheres=False`` / ``planar=False`` say that no
        ``prim`` is a sphere / a planar primitive (that code is skipped).
        """
        pl = prim.clamp(max=max(self.num_planar - 1, 0))
        p = torch.zeros(u.shape[0], 3, dtype=u.dtype, device=u.device)
        n = torch.zeros_like(p)
        if planar and self.num_planar:
            ab = u
            if self._has_tri:     # (the square root warp only where a scene has triangles)
                ab = torch.where(take(self.is_triangle, pl)[:, None], square_to_triangle(u), u)
            p = take(self.origin, pl) + ab[:, :1] * take(self.e1, pl) + ab[:, 1:] * take(self.e2, pl)
            n = take(self.planar_normal, pl)
        if spheres and self.num_spheres:
            si = (prim - self.num_planar).clamp(0, self.num_spheres - 1)
            w = square_to_uniform_sphere(u)
            ps = take(self.center, si) + take(self.radius, si)[:, None] * w
            ns = torch.where(take(self.sphere_flip, si)[:, None], -w, w)
            is_s = (prim >= self.num_planar)[:, None]
            p, n = torch.where(is_s, ps, p), torch.where(is_s, ns, n)
        return p, n
