"""Forward-mode dual numbers on numpy arrays: exact first derivatives of the batched model.

A :class:`Dual` carries a value ``v`` and its derivative ``d`` with respect to one scalar
parameter per leading (design) row; ``d is None`` means "constant" and costs nothing.  Every
operation applies the chain rule exactly, so derivatives are as accurate as the values (no step
size).  Values may be real or complex: the derivative of a complex quantity with respect to a
real parameter is complex, and ``abs2`` (``|z|^2``) gives the real derivative
``2 Re(conj(v) d)``.

Only the operations the batched ride kernel needs are provided.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import special

Array = Any  # numpy array or scalar


class Dual:
    """A value with an optional forward derivative (same shape as the value, or None)."""

    __slots__ = ("d", "v")
    __array_ufunc__ = None  # numpy defers ``ndarray op Dual`` to the Dual's reflected operators

    def __init__(self, v: Array, d: Array | None = None) -> None:
        self.v = v
        self.d = d

    # ------------------------------------------------------------------ arithmetic
    def __add__(self, o: Any) -> Dual:
        ov, od = _vd(o)
        return Dual(self.v + ov, _add(self.d, od))

    __radd__ = __add__

    def __sub__(self, o: Any) -> Dual:
        ov, od = _vd(o)
        return Dual(self.v - ov, _add(self.d, None if od is None else -od))

    def __rsub__(self, o: Any) -> Dual:
        ov, od = _vd(o)
        return Dual(ov - self.v, _add(od, None if self.d is None else -self.d))

    def __neg__(self) -> Dual:
        return Dual(-self.v, None if self.d is None else -self.d)

    def __mul__(self, o: Any) -> Dual:
        ov, od = _vd(o)
        return Dual(self.v * ov, _add(None if self.d is None else self.d * ov, None if od is None else self.v * od))

    __rmul__ = __mul__

    def __truediv__(self, o: Any) -> Dual:
        ov, od = _vd(o)
        q = self.v / ov
        d = _add(None if self.d is None else self.d / ov, None if od is None else -q * od / ov)
        return Dual(q, d)

    def __rtruediv__(self, o: Any) -> Dual:
        ov, od = _vd(o)
        q = ov / self.v
        d = _add(None if od is None else od / self.v, None if self.d is None else -q * self.d / self.v)
        return Dual(q, d)

    def __pow__(self, p: float) -> Dual:
        v = self.v**p
        return Dual(v, None if self.d is None else p * self.v ** (p - 1) * self.d)

    def __matmul__(self, o: Any) -> Dual:
        ov, od = _vd(o)
        return Dual(self.v @ ov, _add(None if self.d is None else self.d @ ov, None if od is None else self.v @ od))

    def __rmatmul__(self, o: Any) -> Dual:
        ov, od = _vd(o)
        return Dual(ov @ self.v, _add(None if od is None else od @ self.v, None if self.d is None else ov @ self.d))

    def __getitem__(self, idx: Any) -> Dual:
        return Dual(self.v[idx], None if self.d is None else self.d[idx])

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of the value."""
        return tuple(np.shape(self.v))

    @property
    def real(self) -> Dual:
        """Real part (the derivative of the real part is the real part of the derivative)."""
        return Dual(np.real(self.v), None if self.d is None else np.real(self.d))

    def conj(self) -> Dual:
        """Complex conjugate."""
        return Dual(np.conj(self.v), None if self.d is None else np.conj(self.d))

    def __repr__(self) -> str:
        return f"Dual(v={self.v!r}, d={self.d!r})"


def _vd(o: Any) -> tuple[Array, Array | None]:
    return (o.v, o.d) if isinstance(o, Dual) else (o, None)


def _add(a: Array | None, b: Array | None) -> Array | None:
    if a is None:
        return b
    if b is None:
        return a
    return a + b


def lift(x: Any) -> Dual:
    """``x`` as a Dual (constants get ``d = None``)."""
    return x if isinstance(x, Dual) else Dual(x)


def _unary(x: Any, f: Any, df: Any) -> Dual:
    x = lift(x)
    v = f(x.v)
    return Dual(v, None if x.d is None else df(x.v, v) * x.d)


def sqrt(x: Any) -> Dual:
    """Principal square root."""
    return _unary(x, np.sqrt, lambda _u, v: 0.5 / v)


def exp(x: Any) -> Dual:
    """Exponential."""
    return _unary(x, np.exp, lambda _u, v: v)


def log(x: Any) -> Dual:
    """Natural logarithm."""
    return _unary(x, np.log, lambda u, _v: 1.0 / u)


def cosh_sinh(x: Any) -> tuple[Dual, Dual]:
    """``(cosh x, sinh x)`` sharing one evaluation of each."""
    x = lift(x)
    c, s = np.cosh(x.v), np.sinh(x.v)
    if x.d is None:
        return Dual(c), Dual(s)
    return Dual(c, s * x.d), Dual(s, c * x.d)


def abs2(x: Any) -> Dual:
    """``|x|^2`` (real), with derivative ``2 Re(conj(v) d)``."""
    x = lift(x)
    v = np.real(x.v) ** 2 + np.imag(x.v) ** 2
    return Dual(v, None if x.d is None else 2.0 * np.real(np.conj(x.v) * x.d))


def where(cond: Array, a: Any, b: Any) -> Dual:
    """Elementwise ``a if cond else b`` (derivatives follow the chosen branch)."""
    a, b = lift(a), lift(b)
    v = np.where(cond, a.v, b.v)
    if a.d is None and b.d is None:
        return Dual(v)
    da = a.d if a.d is not None else np.zeros_like(a.v)
    db = b.d if b.d is not None else np.zeros_like(b.v)
    return Dual(v, np.where(cond, da, db))


def maximum(a: Any, b: Any) -> Dual:
    """Elementwise maximum (at a tie the derivative is the mean of both sides')."""
    a, b = lift(a), lift(b)
    v = np.maximum(a.v, b.v)
    if a.d is None and b.d is None:
        return Dual(v)
    da = a.d if a.d is not None else np.zeros_like(a.v)
    db = b.d if b.d is not None else np.zeros_like(b.v)
    d = np.where(a.v > b.v, da, np.where(b.v > a.v, db, 0.5 * (da + db)))
    return Dual(v, d)


def solve(a: Any, b: Any) -> Dual:
    """``a^-1 b`` for stacks of square matrices; ``d(a^-1 b) = a^-1 (db - da x)``."""
    a, b = lift(a), lift(b)
    x = np.linalg.solve(a.v, b.v)
    if a.d is None and b.d is None:
        return Dual(x)
    rhs = b.d if b.d is not None else np.zeros_like(x)
    if a.d is not None:
        rhs = rhs - a.d @ x
    return Dual(x, np.linalg.solve(a.v, rhs))


def trapezoid(y: Any, x: Array, axis: int = -1) -> Dual:
    """Trapezoidal integral along ``axis`` (linear, so the derivative integrates the same way)."""
    y = lift(y)
    v = np.trapezoid(y.v, x, axis=axis)
    return Dual(v, None if y.d is None else np.trapezoid(y.d, x, axis=axis))


def _j1_over_j0(k: np.ndarray, terms: int) -> np.ndarray:
    """``J1(k)/J0(k)`` by the backward recurrence ``r_m = 1 / (2m/k - r_{m+1})`` (Miller), ``r_M = 0``."""
    r = np.zeros_like(k)
    inv = 1.0 / k
    for m in range(terms, 0, -1):
        r = 1.0 / ((2.0 * m) * inv - r)
    return r


def dissipative_factor(kappa: Any) -> Dual:
    """``N = sqrt(-J0(k)/J2(k))`` of the exact viscous laminar line, with ``dN/dk`` exact.

    With ``J2 = (2/k) J1 - J0``, ``-J0/J2 = 1 / (1 - (2/k) rho)`` where ``rho = J1/J0`` and
    ``d rho/dk = 1 - rho/k + rho^2``.  ``rho`` comes from the backward recurrence for
    ``0.2 <= |k| <= 60`` (enough terms for full double precision, checked against scipy's
    Bessel functions in the tests); elsewhere ``-J0/J2`` and ``rho`` from ``scipy.special.jve``
    (and, below ``|k| = 1e-3``, the series ``-8/k^2 + 4/3 + k^2/36``), as in
    :func:`hisrig.model.elements.propagation_factor`.
    """
    kappa = lift(kappa)
    k = np.asarray(kappa.v, dtype=complex)
    ak = np.abs(k)
    fast = (ak >= 0.2) & (ak <= 60.0)
    rho = np.empty_like(k)
    if np.any(fast):
        kf = k[fast]
        rho[fast] = _j1_over_j0(kf, int(float(np.max(np.abs(kf)))) + 16)
    slow = ~fast
    ratio = np.empty_like(k)
    if np.any(slow):
        ks = k[slow]
        with np.errstate(all="ignore"):
            j0, j1, j2 = special.jve(0, ks), special.jve(1, ks), special.jve(2, ks)
            rho[slow] = j1 / j0
            ratio[slow] = -j0 / j2
    with np.errstate(all="ignore"):
        ratio[fast] = 1.0 / (1.0 - 2.0 * rho[fast] / k[fast])
    tiny = ak < 1e-3
    if np.any(tiny):
        k2 = k[tiny] ** 2
        ratio[tiny] = -8.0 / k2 + 4.0 / 3.0 + k2 / 36.0
    n = np.sqrt(ratio)
    n = np.where(n.real < 0, -n, n)
    if kappa.d is None:
        return Dual(n)
    with np.errstate(all="ignore"):
        drho = 1.0 - rho / k + rho * rho
        dratio = ratio * ratio * (-2.0 * rho / (k * k) + (2.0 / k) * drho)
    if np.any(tiny):
        dratio[tiny] = 16.0 / (k[tiny] ** 3) + k[tiny] / 18.0
    return Dual(n, dratio / (2.0 * n) * kappa.d)
