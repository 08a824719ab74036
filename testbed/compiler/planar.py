"""Planar kinematics of a serial arm with parallel axes, in relative joint angles.

q = 0 is the arm hanging straight down (gravity in the plane, -y); link k points
along (sin Q_k, -cos Q_k) with Q_k = q_1 + ... + q_k.  The functions take the
trigonometric functions as arguments, so the same code serves sympy (the
derivation) and numpy (plots, tests).
"""

from __future__ import annotations

import math
from typing import Callable, Sequence


def absolute_angles(q: Sequence) -> list:
    """Q_k = q_1 + ... + q_k, the absolute angle of every link.

    >>> absolute_angles([0.1, 0.2])
    [0.1, 0.30000000000000004]
    """
    out, total = [], 0
    for qk in q:
        total = total + qk
        out.append(total)
    return out


def direction(Q, sin: Callable = math.sin, cos: Callable = math.cos) -> tuple:
    """Unit vector along a link at absolute angle Q (0: straight down)."""
    return (sin(Q), -cos(Q))


def axis_points(q: Sequence, lengths: Sequence, sin: Callable = math.sin, cos: Callable = math.cos) -> list:
    """Joint axes P_0 = (0, 0), P_1, ..., and the tip P_n.

    >>> [tuple(round(c, 12) for c in p) for p in axis_points([0.0, math.pi / 2], [1.0, 0.5])]
    [(0, 0), (0.0, -1.0), (0.5, -1.0)]
    """
    points = [(0, 0)]
    for Q, length in zip(absolute_angles(q), lengths):
        d = direction(Q, sin, cos)
        x, y = points[-1]
        points.append((x + length * d[0], y + length * d[1]))
    return points


def point_on_link(q: Sequence, lengths: Sequence, link: int, distance, sin: Callable = math.sin,
                  cos: Callable = math.cos) -> tuple:
    """The point at `distance` from link `link`'s own axis (0-based), along the link."""
    base = axis_points(q[:link], lengths[:link], sin, cos)[-1]
    d = direction(absolute_angles(q[:link + 1])[-1], sin, cos)
    return (base[0] + distance * d[0], base[1] + distance * d[1])


def point_terms(lengths: Sequence, link: int, distance) -> list[tuple[int, object]]:
    """A point on link `link` at `distance` from its axis as (link k, length d_k) terms:
    r = sum_k d_k (sin Q_k, -cos Q_k).

    >>> point_terms(["l1", "l2"], 1, "c2")
    [(0, 'l1'), (1, 'c2')]
    """
    return [(k, lengths[k]) for k in range(link)] + [(link, distance)]


def translational_mass(mass, terms: Sequence[tuple[int, object]], n_links: int, q: Sequence,
                       cos: Callable = math.cos) -> list[list]:
    """The point mass's contribution to the mass matrix over the link angles, in closed form:
    M_ij = m sum_{k >= i} sum_{l >= j} d_k d_l cos(Q_k - Q_l) (dr/dq_i . dr/dq_j).

    >>> translational_mass(1.0, [(0, 1.0), (1, 0.5)], 2, [0.0, 0.0])
    [[2.25, 0.75], [0.75, 0.25]]
    """
    out = [[0 for _ in range(n_links)] for _ in range(n_links)]
    for i in range(n_links):
        for j in range(n_links):
            total = 0
            for k, dk in terms:
                if k < i:
                    continue
                for l, dl in terms:
                    if l < j:
                        continue
                    lo, hi = min(k, l), max(k, l)
                    angle = sum(q[lo + 1:hi + 1], 0)
                    total = total + dk * dl * (cos(angle) if hi > lo else 1)
            out[i][j] = mass * total
    return out
