"""Compiled kernels of :mod:`bonesph.morphometry` (imported lazily).

- :func:`ridge_flags`, :func:`paint_spheres`: local thickness (``thickness.py``), any voxel
  shape; :func:`ridge_flags_lattice`, :func:`paint_lattice`: the same on cubic voxels in
  integer lattice arithmetic, with the discrete containment test that removes most spheres;
  :func:`edt_squared`, their distance transform (scipy.ndimage's is the reference).
- :func:`mil_intercepts`: intercepts along parallel test lines (``fabric.py``).
- :func:`isosurface_sums`: volume, area and area derivative of an iso-surface (``smi.py``).

Each has a plain NumPy reference with the same meaning in the module that uses it.
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["ridge_flags", "paint_spheres", "ridge_flags_lattice", "paint_lattice", "isqrt", "edt_squared",
           "EDT_INF", "trilinear", "line_samples", "mil_intercepts", "isosurface_sums",
           "CUBE_TETS", "LINE_COLUMNS"]


@nb.njit(parallel=True, cache=True)
def ridge_flags(dist, sz, sy, sx, k0, k1):
    """True where the sphere of radius dist[p] is not inside a 26-neighbour's sphere, for
    the rows k0 <= k < k1 (shape (k1 - k0, ny, nx); the neighbours read from all of dist).

    Sphere p lies inside sphere q when dist[q] >= dist[p] + |p - q|.
    """
    nz, ny, nx = dist.shape
    keep = np.zeros((k1 - k0, ny, nx), dtype=np.bool_)
    for kr in nb.prange(k1 - k0):
        k = k0 + kr
        for j in range(ny):
            for i in range(nx):
                r = dist[k, j, i]
                if r <= 0:
                    continue
                covered = False
                for dk in range(-1, 2):
                    kk = k + dk
                    if kk < 0 or kk >= nz:
                        continue
                    for dj in range(-1, 2):
                        jj = j + dj
                        if jj < 0 or jj >= ny:
                            continue
                        for di in range(-1, 2):
                            ii = i + di
                            if ii < 0 or ii >= nx or (dk == 0 and dj == 0 and di == 0):
                                continue
                            step = np.sqrt((dk * sz) ** 2 + (dj * sy) ** 2 + (di * sx) ** 2)
                            if dist[kk, jj, ii] >= (r + step) * (1.0 + 1e-9):
                                covered = True
                                break
                        if covered:
                            break
                    if covered:
                        break
                keep[kr, j, i] = not covered
    return keep


@nb.njit(parallel=True, cache=True)
def paint_spheres(out, idx, radius, sz, sy, sx):
    """out[x] = max(out[x], 2 r_p) for voxels x strictly inside sphere (p, r_p).

    ``idx`` is sorted by z; the volume is split into z-slabs and each slab is written by
    one thread only, so the maximum needs no atomics.
    """
    nz, ny, nx = out.shape
    m = idx.shape[0]
    rmax = 0.0
    for n in range(m):
        if radius[n] > rmax:
            rmax = radius[n]
    reach = int(np.ceil(rmax / sz)) + 1
    nslab = min(nz, 64)
    zc = idx[:, 0]
    for s in nb.prange(nslab):
        z0 = (s * nz) // nslab
        z1 = ((s + 1) * nz) // nslab
        lo = np.searchsorted(zc, z0 - reach)
        hi = np.searchsorted(zc, z1 + reach)
        for n in range(lo, hi):
            pk, pj, pi = idx[n, 0], idx[n, 1], idx[n, 2]
            r = radius[n]
            # strict inclusion; the relative 1e-9 keeps a boundary voxel at exactly d(p)
            # out under rounding
            r2 = r * r * (1.0 - 1e-9)
            tau = np.float32(2.0 * r)
            rk = int(r / sz)
            rj = int(r / sy)
            ri = int(r / sx)
            ka = max(pk - rk, z0)
            kb = min(pk + rk, z1 - 1)
            for k in range(ka, kb + 1):
                dz2 = ((k - pk) * sz) ** 2
                for j in range(max(pj - rj, 0), min(pj + rj, ny - 1) + 1):
                    dzy2 = dz2 + ((j - pj) * sy) ** 2
                    if dzy2 >= r2:
                        continue
                    for i in range(max(pi - ri, 0), min(pi + ri, nx - 1) + 1):
                        d2 = dzy2 + ((i - pi) * sx) ** 2
                        if d2 < r2 and out[k, j, i] < tau:
                            out[k, j, i] = tau
    return out


#: Squared distance of a voxel with no outside voxel on any of its lines (int32 sentinel).
EDT_INF = np.int32(2**31 - 1)


@nb.njit(cache=True)
def _envelope(f, n, out, v, zb):
    """out[q] = min_p (f[p] + (q - p)^2) over the sites with f[p] < EDT_INF: the lower
    envelope of parabolas (Felzenszwalb & Huttenlocher 2012, Theory Comput 8:415), exact on
    integers (an envelope break lies at a rational with denominator < 2n, never within
    float64 rounding of an integer unless it is one, where both parabolas agree)."""
    k = -1
    for q in range(n):
        fq = f[q]
        if fq >= EDT_INF:
            continue
        if k < 0:
            k = 0
            v[0] = q
            zb[0] = -np.inf
            zb[1] = np.inf
            continue
        while True:  # drop the parabolas the new one hides (zb[0] = -inf stops at k = 0)
            p = v[k]
            s = ((fq + q * q) - (f[p] + p * p)) / (2.0 * (q - p))
            if s <= zb[k]:
                k -= 1
            else:
                break
        k += 1
        v[k] = q
        zb[k] = s
        zb[k + 1] = np.inf
    if k < 0:
        for q in range(n):
            out[q] = EDT_INF
        return
    k = 0
    for q in range(n):
        while zb[k + 1] < q:
            k += 1
        p = v[k]
        out[q] = (q - p) * (q - p) + f[p]


@nb.njit(parallel=True, cache=True)
def edt_squared(mask):
    """Squared Euclidean distance [voxels^2] from each True voxel centre to the nearest
    False one (0 on False voxels; EDT_INF where a voxel's lines hold no False voxel at
    all), int32, cubic voxels: three separable passes (x by two sweeps, then y and z by
    lower envelopes), in parallel over planes. Outside the array nothing is False (the
    structure continues), as in scipy.ndimage.distance_transform_edt."""
    nz, ny, nx = mask.shape
    out = np.empty((nz, ny, nx), dtype=np.int32)
    big = nx + ny + nz + 1
    for k in nb.prange(nz):  # x: distance to the nearest False voxel of the row
        for j in range(ny):
            last = -big
            for i in range(nx):
                if not mask[k, j, i]:
                    last = i
                out[k, j, i] = i - last
            last = nx + big
            for i in range(nx - 1, -1, -1):
                if not mask[k, j, i]:
                    last = i
                d = min(out[k, j, i], last - i)
                out[k, j, i] = d * d if d < big else EDT_INF
    for k in nb.prange(nz):  # y, column by column within the plane
        f = np.empty(ny, dtype=np.int64)
        g = np.empty(ny, dtype=np.int64)
        v = np.empty(ny, dtype=np.int64)
        zb = np.empty(ny + 1, dtype=np.float64)
        for i in range(nx):
            for j in range(ny):
                f[j] = out[k, j, i]
            _envelope(f, ny, g, v, zb)
            for j in range(ny):
                out[k, j, i] = min(g[j], EDT_INF)
    block = 16
    for j in nb.prange(ny):  # z, in blocks of columns gathered row by row
        f = np.empty((block, nz), dtype=np.int64)
        g = np.empty(nz, dtype=np.int64)
        v = np.empty(nz, dtype=np.int64)
        zb = np.empty(nz + 1, dtype=np.float64)
        for i0 in range(0, nx, block):
            w = min(block, nx - i0)
            for k in range(nz):
                for b in range(w):
                    f[b, k] = out[k, j, i0 + b]
            for b in range(w):
                _envelope(f[b], nz, g, v, zb)
                for k in range(nz):
                    out[k, j, i0 + b] = min(g[k], EDT_INF)
    return out


@nb.njit(cache=True)
def isqrt(n):
    """floor(sqrt(n)) of an integer n >= 0, exact (n < 2^52)."""
    r = int(np.sqrt(float(n)))
    while r * r > n:
        r -= 1
    while (r + 1) * (r + 1) <= n:
        r += 1
    return r


@nb.njit(parallel=True, cache=True)
def ridge_flags_lattice(p2, qmin, offset_class, offset_m2, reach, k0, k1):
    """True where the lattice ball of a voxel is inside no other voxel's within ``reach``,
    for the rows k0 <= k < k1 (shape (k1 - k0, ny, nx)).

    Cubic voxels, voxel units: voxel p paints the lattice ball {x : |x - p|^2 < p2[p]}
    (p2 the squared distance to the nearest outside voxel centre, an integer). That ball
    lies inside the ball of a voxel q = p + e when p2[q] >= Q(p2[p], e), the smallest such
    squared radius: ``qmin[c, P]`` tabulated for P below ``qmin.shape[1]`` (the offset's
    class c = ``offset_class[|e_z|, |e_y|, |e_x|]``, -1 for e = 0), and past the table the
    sufficient bound P + m + ceil(2 sqrt((P - 1) m)) (m = |e|^2 = ``offset_m2[c]``: every x
    of the ball has |x - q| <= sqrt(P - 1) + sqrt(m)). Exact either way: a removed ball
    paints nothing the containing one does not.
    """
    nz, ny, nx = p2.shape
    ntab = qmin.shape[1]
    keep = np.zeros((k1 - k0, ny, nx), dtype=np.bool_)
    for kr in nb.prange(k1 - k0):
        k = k0 + kr
        for j in range(ny):
            for i in range(nx):
                p = p2[k, j, i]
                if p <= 0:
                    continue
                covered = False
                for dk in range(-reach, reach + 1):
                    kk = k + dk
                    if kk < 0 or kk >= nz:
                        continue
                    for dj in range(-reach, reach + 1):
                        jj = j + dj
                        if jj < 0 or jj >= ny:
                            continue
                        for di in range(-reach, reach + 1):
                            ii = i + di
                            if ii < 0 or ii >= nx:
                                continue
                            c = offset_class[abs(dk), abs(dj), abs(di)]
                            if c < 0:
                                continue
                            if p < ntab:
                                need = qmin[c, p]
                            else:
                                m = offset_m2[c]
                                t = 4 * (p - 1) * m
                                r = isqrt(t)
                                if r * r < t:
                                    r += 1
                                need = p + m + r
                            if p2[kk, jj, ii] >= need:
                                covered = True
                                break
                        if covered:
                            break
                    if covered:
                        break
                keep[kr, j, i] = not covered
    return keep


@nb.njit(cache=True)
def _next_unpainted(row, i):
    """The first unpainted index >= i of a row whose painted voxels point past themselves
    (a union-find with path compression: amortised constant time)."""
    r = i
    while row[r] != r:
        r = row[r]
    while row[i] != r:
        nxt = row[i]
        row[i] = r
        i = nxt
    return r


@nb.njit(parallel=True, cache=True)
def paint_lattice(out, idx, p2, tau):
    """out[x] = the largest tau_p over the lattice balls {x : |x - p|^2 < p2_p} that hold x
    (voxel units, cubic voxels; ``out`` zero on entry, and zero where no ball reaches).

    The volume is split into z-slabs, each written by one thread. Within a slab the balls
    are painted from the largest tau down, so the first ball to reach a voxel sets it; the
    painted voxels of each row are skipped by a union-find over the row, so a ball costs
    one step per row it crosses plus one per voxel it paints first, not one per voxel it
    covers (the marrow's balls cover every voxel hundreds of times). Each row's span is
    exact (integer square roots). ``idx`` sorted by z.
    """
    nz, ny, nx = out.shape
    m = idx.shape[0]
    pmax = 1
    for n in range(m):
        if p2[n] > pmax:
            pmax = p2[n]
    reach = isqrt(pmax - 1) + 1
    # slabs at least a sphere's reach thick (a ball crossing many slabs is set up in each)
    nslab = max(1, min(nz, 64, nz // reach))
    zc = idx[:, 0]
    for s in nb.prange(nslab):
        z0 = (s * nz) // nslab
        z1 = ((s + 1) * nz) // nslab
        lo = np.searchsorted(zc, z0 - reach)
        hi = np.searchsorted(zc, z1 + reach)
        if hi <= lo:
            continue
        order = np.argsort(-tau[lo:hi], kind="mergesort")
        nxt = np.empty((z1 - z0, ny, nx + 1), dtype=np.int32)
        for k in range(z1 - z0):
            for j in range(ny):
                for i in range(nx + 1):
                    nxt[k, j, i] = i
        for o in range(hi - lo):
            n = lo + order[o]
            pk, pj, pi = idx[n, 0], idx[n, 1], idx[n, 2]
            inner = p2[n] - 1  # |x - p|^2 <= p2 - 1
            t = tau[n]
            rk = isqrt(inner)
            for k in range(max(pk - rk, z0), min(pk + rk, z1 - 1) + 1):
                remk = inner - (k - pk) * (k - pk)
                rj = isqrt(remk)
                row_k = nxt[k - z0]
                for j in range(max(pj - rj, 0), min(pj + rj, ny - 1) + 1):
                    w = isqrt(remk - (j - pj) * (j - pj))
                    ib = min(pi + w, nx - 1)
                    row = row_k[j]
                    i = _next_unpainted(row, max(pi - w, 0))
                    while i <= ib:
                        out[k, j, i] = t
                        row[i] = i + 1
                        i = _next_unpainted(row, i + 1)
    return out


# --------------------------------------------------------------------------------------
# Mean intercept length (bonesph.morphometry.fabric)
# --------------------------------------------------------------------------------------

#: Columns of the per-direction line table ``lines`` passed to :func:`mil_intercepts`.
LINE_DIR, LINE_U, LINE_V = 0, 3, 6  # unit vectors d, u, v [z, y, x], 3 columns each
LINE_U0, LINE_V0, LINE_DU, LINE_DV, LINE_OU, LINE_OV = 9, 10, 11, 12, 13, 14
LINE_COLUMNS = 15


@nb.njit(cache=True)
def _chord(p, d, extent):
    """Parameters (t_lo, t_hi) where the line p + t d crosses the box [0, extent)."""
    t_lo = -np.inf
    t_hi = np.inf
    for a in range(3):
        if abs(d[a]) < 1e-12:
            if p[a] < 0.0 or p[a] >= extent[a]:
                return 0.0, 0.0
            continue
        t1 = -p[a] / d[a]
        t2 = (extent[a] - p[a]) / d[a]
        t_lo = max(t_lo, min(t1, t2))
        t_hi = min(t_hi, max(t1, t2))
    return t_lo, t_hi


@nb.njit(cache=True)
def trilinear(field, gz, gy, gx):
    """field at the point (gz, gy, gx) [voxel-centre index units], linear between the voxel
    centres and constant beyond the outermost ones."""
    nz, ny, nx = field.shape
    gz = min(max(gz, 0.0), nz - 1.0)
    gy = min(max(gy, 0.0), ny - 1.0)
    gx = min(max(gx, 0.0), nx - 1.0)
    kz = min(int(gz), nz - 2)
    ky = min(int(gy), ny - 2)
    kx = min(int(gx), nx - 2)
    wz, wy, wx = gz - kz, gy - ky, gx - kx
    c00 = field[kz, ky, kx] + wx * (field[kz, ky, kx + 1] - field[kz, ky, kx])
    c01 = field[kz, ky + 1, kx] + wx * (field[kz, ky + 1, kx + 1] - field[kz, ky + 1, kx])
    c10 = field[kz + 1, ky, kx] + wx * (field[kz + 1, ky, kx + 1] - field[kz + 1, ky, kx])
    c11 = field[kz + 1, ky + 1, kx] + wx * (field[kz + 1, ky + 1, kx + 1] - field[kz + 1, ky + 1, kx])
    c0 = c00 + wy * (c01 - c00)
    c1 = c10 + wy * (c11 - c10)
    return c0 + wz * (c1 - c0)


@nb.njit(cache=True)
def line_samples(p, d, extent, spacing, start, step):
    """First sample of a line [voxel-centre index units], the step between samples in the
    same units, and the number of samples: t = t_lo + (start + q) step < t_hi."""
    t_lo, t_hi = _chord(p, d, extent)
    if not t_hi > t_lo:
        return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0
    count = int(np.ceil((t_hi - t_lo) / step - start))
    t0 = t_lo + start * step
    g0 = ((p[0] + t0 * d[0]) / spacing[0] - 0.5, (p[1] + t0 * d[1]) / spacing[1] - 0.5,
          (p[2] + t0 * d[2]) / spacing[2] - 0.5)
    dg = (step * d[0] / spacing[0], step * d[1] / spacing[1], step * d[2] / spacing[2])
    return g0, dg, max(count, 0)


@nb.njit(parallel=True, cache=True)
def mil_intercepts(field, cells, level, spacing, lines, starts, grid, step):
    """Sampled length and phase changes along a grid of parallel lines per direction.

    Line (i, j) of direction m runs through
    p = c + (u0 + (i + ou) du) u + (v0 + (j + ov) dv) v, c the centre of the box
    [0, n_z s_z) x [0, n_y s_y) x [0, n_x s_x) [mm], and is sampled at
    t = t_lo + (starts[m, i, j] + q) step, q = 0, 1, ... while t < t_hi. A sample is bone
    where the trilinearly interpolated field exceeds ``level``; an intercept is a change of
    phase between consecutive samples; the length is (samples - 1) step, the span the
    intercepts were looked for on.

    ``cells[k, j, i]`` (shape n - 1 on each axis) says whether the 8 voxel centres of the
    cell with lower corner (k, j, i) are all marrow (0), all bone (1) or mixed (2): only a
    sample in a mixed cell needs the interpolation (and the field's memory).

    Returns:
        (length [mm], intercepts), float64 and int64 arrays of shape (m,).
    """
    nz, ny, nx = field.shape
    ndir = lines.shape[0]
    length = np.zeros(ndir)
    count = np.zeros(ndir, dtype=np.int64)
    extent = np.array([nz * spacing[0], ny * spacing[1], nx * spacing[2]])
    for m in nb.prange(ndir):
        d = lines[m, LINE_DIR:LINE_DIR + 3]
        u = lines[m, LINE_U:LINE_U + 3]
        v = lines[m, LINE_V:LINE_V + 3]
        p = np.empty(3)
        total = 0.0
        hits = 0
        for i in range(grid):
            a = lines[m, LINE_U0] + (i + lines[m, LINE_OU]) * lines[m, LINE_DU]
            for j in range(grid):
                b = lines[m, LINE_V0] + (j + lines[m, LINE_OV]) * lines[m, LINE_DV]
                for c in range(3):
                    p[c] = 0.5 * extent[c] + a * u[c] + b * v[c]
                g0, dg, samples = line_samples(p, d, extent, spacing, starts[m, i, j], step)
                prev = False
                for q in range(samples):
                    gz = min(max(g0[0] + q * dg[0], 0.0), nz - 1.0)
                    gy = min(max(g0[1] + q * dg[1], 0.0), ny - 1.0)
                    gx = min(max(g0[2] + q * dg[2], 0.0), nx - 1.0)
                    code = cells[min(int(gz), nz - 2), min(int(gy), ny - 2), min(int(gx), nx - 2)]
                    if code == 2:
                        here = trilinear(field, gz, gy, gx) > level
                    else:
                        here = code == 1
                    if q > 0 and here != prev:
                        hits += 1
                    prev = here
                if samples > 1:
                    total += (samples - 1) * step
        length[m] = total
        count[m] = hits
    return length, count


# --------------------------------------------------------------------------------------
# Iso-surface of a smoothed volume (bonesph.morphometry.smi)
# --------------------------------------------------------------------------------------

#: The six tetrahedra of a cube around its diagonal 0-7 (corner c = 4 dz + 2 dy + dx).
#: Every cube uses the same diagonals, so the tetrahedra of neighbouring cubes share faces
#: and the iso-surface has no cracks.
CUBE_TETS = np.array([[0, 1, 3, 7], [0, 1, 5, 7], [0, 2, 3, 7],
                      [0, 2, 6, 7], [0, 4, 5, 7], [0, 4, 6, 7]], dtype=np.int64)


@nb.njit(cache=True)
def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@nb.njit(cache=True)
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@nb.njit(cache=True)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@nb.njit(cache=True)
def _tet_volume(p0, p1, p2, p3):
    """|det(p1 - p0, p2 - p0, p3 - p0)| / 6 [mm^3]."""
    return abs(_dot(_sub(p1, p0), _cross(_sub(p2, p0), _sub(p3, p0)))) / 6.0


@nb.njit(cache=True)
def _crossing(pos, val, grad, a, b, level):
    """Where the linear field crosses ``level`` on edge a-b: (point, outward unit normal, ok).

    The normal is n = -g / |g|, g the gradient interpolated linearly along the edge; ok is
    False where g vanishes.
    """
    t = (level - val[a]) / (val[b] - val[a])
    x = (pos[a, 0] + t * (pos[b, 0] - pos[a, 0]), pos[a, 1] + t * (pos[b, 1] - pos[a, 1]),
         pos[a, 2] + t * (pos[b, 2] - pos[a, 2]))
    g = (grad[a, 0] + t * (grad[b, 0] - grad[a, 0]), grad[a, 1] + t * (grad[b, 1] - grad[a, 1]),
         grad[a, 2] + t * (grad[b, 2] - grad[a, 2]))
    size = np.sqrt(_dot(g, g))
    if size == 0.0:
        return x, (0.0, 0.0, 0.0), False
    return x, (-g[0] / size, -g[1] / size, -g[2] / size), True


@nb.njit(cache=True)
def _triangle(x0, x1, x2, n0, n1, n2, normals_ok):
    """Area A and dA/dr of a triangle whose corners move by r n_k.

    A = |N| / 2 with N = e1 x e2, e1 = x1 - x0, e2 = x2 - x0;
    dA/dr = N/|N| . ((n1 - n0) x e2 + e1 x (n2 - n0)) / 2.
    """
    e1 = _sub(x1, x0)
    e2 = _sub(x2, x0)
    nn = _cross(e1, e2)
    size = np.sqrt(_dot(nn, nn))
    if size == 0.0 or not normals_ok:
        return 0.5 * size, 0.0
    d1 = _cross(_sub(n1, n0), e2)
    d2 = _cross(e1, _sub(n2, n0))
    return 0.5 * size, 0.5 * (_dot(nn, d1) + _dot(nn, d2)) / size


@nb.njit(cache=True)
def _corner(pos, c):
    return (pos[c, 0], pos[c, 1], pos[c, 2])


@nb.njit(cache=True)
def _tet_sums(pos, val, grad, t0, t1, t2, t3, level):
    """(inside volume, area, dA/dr) of the tetrahedron (t0, t1, t2, t3) of a cube.

    Inside: val > level. One corner inside (or outside): the surface is one triangle on its
    three edges and the small tetrahedron at that corner has the volume fraction
    prod_k t_k of the whole (t_k the crossing's fraction along edge k). Two inside (a, b)
    and two outside (c, d): a quadrilateral ac-ad-bd-bc, two triangles, and the inside is
    the prism (a, ac, ad)-(b, bc, bd), three tetrahedra.
    """
    tet = (t0, t1, t2, t3)
    ins = 0
    for k in range(4):
        if val[tet[k]] > level:
            ins += 1
    if ins == 0:
        return 0.0, 0.0, 0.0
    full = _tet_volume(_corner(pos, t0), _corner(pos, t1), _corner(pos, t2), _corner(pos, t3))
    if ins == 4:
        return full, 0.0, 0.0
    if ins == 2:
        a = b = c = d = -1
        for k in range(4):
            if val[tet[k]] > level:
                if a < 0:
                    a = tet[k]
                else:
                    b = tet[k]
            elif c < 0:
                c = tet[k]
            else:
                d = tet[k]
        xac, nac, ok1 = _crossing(pos, val, grad, a, c, level)
        xad, nad, ok2 = _crossing(pos, val, grad, a, d, level)
        xbd, nbd, ok3 = _crossing(pos, val, grad, b, d, level)
        xbc, nbc, ok4 = _crossing(pos, val, grad, b, c, level)
        ok = ok1 and ok2 and ok3 and ok4
        s1, d1 = _triangle(xac, xad, xbd, nac, nad, nbd, ok)
        s2, d2 = _triangle(xac, xbd, xbc, nac, nbd, nbc, ok)
        pa = _corner(pos, a)
        vol = (_tet_volume(pa, xac, xad, xbd) + _tet_volume(pa, xac, xbc, xbd)
               + _tet_volume(pa, _corner(pos, b), xbc, xbd))
        return vol, s1 + s2, d1 + d2
    # the odd corner: the one inside when ins == 1, the one outside when ins == 3
    odd = -1
    for k in range(4):
        if (val[tet[k]] > level) == (ins == 1):
            odd = tet[k]
    others = (-1, -1, -1)
    o = 0
    for k in range(4):
        if tet[k] != odd:
            if o == 0:
                others = (tet[k], others[1], others[2])
            elif o == 1:
                others = (others[0], tet[k], others[2])
            else:
                others = (others[0], others[1], tet[k])
            o += 1
    x0, n0, ok0 = _crossing(pos, val, grad, odd, others[0], level)
    x1, n1, ok1 = _crossing(pos, val, grad, odd, others[1], level)
    x2, n2, ok2 = _crossing(pos, val, grad, odd, others[2], level)
    s, ds = _triangle(x0, x1, x2, n0, n1, n2, ok0 and ok1 and ok2)
    frac = 1.0
    for k in range(3):
        frac *= (level - val[odd]) / (val[others[k]] - val[odd])
    vol = full * frac if ins == 1 else full * (1.0 - frac)
    return vol, s, ds


@nb.njit(cache=True)
def _gradient(f, k, j, i, spacing, out):
    """Central-difference gradient of f at grid point (k, j, i) [1/mm]; one-sided at the border."""
    nz, ny, nx = f.shape
    idx = (k, j, i)
    size = (nz, ny, nx)
    for a in range(3):
        lo = max(idx[a] - 1, 0)
        hi = min(idx[a] + 1, size[a] - 1)
        if a == 0:
            fl, fh = f[lo, j, i], f[hi, j, i]
        elif a == 1:
            fl, fh = f[k, lo, i], f[k, hi, i]
        else:
            fl, fh = f[k, j, lo], f[k, j, hi]
        out[a] = (fh - fl) / ((hi - lo) * spacing[a])


@nb.njit(parallel=True, cache=True)
def isosurface_sums(field, level, spacing):
    """Volume inside, area and area derivative of the iso-surface field = level.

    The field is linear on the six tetrahedra of each cube of 8 neighbouring voxel centres
    (marching tetrahedra). Inside: field > level. The surface moves along its outward unit
    normal n = -grad f / |grad f| (gradient by central differences, linear along each edge).

    Returns:
        (volume [mm^3], area [mm^2], d area / d r [mm]) over the box spanned by the voxel
        centres, [0, (n_z - 1) s_z] x [0, (n_y - 1) s_y] x [0, (n_x - 1) s_x].
    """
    nz, ny, nx = field.shape
    cube_volume = spacing[0] * spacing[1] * spacing[2]
    volume = 0.0
    area = 0.0
    darea = 0.0
    for k in nb.prange(nz - 1):
        pos = np.empty((8, 3))
        val = np.empty(8)
        grad = np.empty((8, 3))
        for j in range(ny - 1):
            for i in range(nx - 1):
                ins = 0
                for c in range(8):
                    dz, dy, dx = c >> 2, (c >> 1) & 1, c & 1
                    val[c] = field[k + dz, j + dy, i + dx]
                    if val[c] > level:
                        ins += 1
                if ins == 0:
                    continue
                if ins == 8:
                    volume += cube_volume
                    continue
                for c in range(8):
                    dz, dy, dx = c >> 2, (c >> 1) & 1, c & 1
                    pos[c, 0] = (k + dz) * spacing[0]
                    pos[c, 1] = (j + dy) * spacing[1]
                    pos[c, 2] = (i + dx) * spacing[2]
                    _gradient(field, k + dz, j + dy, i + dx, spacing, grad[c])
                for t in range(6):
                    v, s, ds = _tet_sums(pos, val, grad, CUBE_TETS[t, 0], CUBE_TETS[t, 1],
                                         CUBE_TETS[t, 2], CUBE_TETS[t, 3], level)
                    volume += v
                    area += s
                    darea += ds
    return volume, area, darea
