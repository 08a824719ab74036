"""testbed's KKT factorization (testbed/optimal/kkt.c) against dense linear algebra.

Ipopt calls it through MA27's convention; these tests call the same four entry points through
ctypes on saddle-point matrices [H J'; J 0] with indefinite H, and check what Ipopt relies on:
the solution of K x = b, the number of negative pivots (the inertia Ipopt corrects with), and a
singular matrix reported as singular (IFLAG = -5), never a wrong solution.
"""

from __future__ import annotations

import ctypes

import numpy as np
import pytest
import scipy.sparse as sp

from testbed.optimal.transcription import kkt_library, kkt_solver_options

I = ctypes.c_int


def _ptr(a):
    return a.ctypes.data_as(ctypes.c_void_p)


class Factor:
    """The MA27-convention calls as Ipopt makes them: analysis, factorization, solves."""

    def __init__(self, K, pivtol: float = 1e-8):
        lib = ctypes.CDLL(kkt_library())
        Ku = sp.triu(sp.csc_matrix(K)).tocoo()
        n, nz = Ku.shape[0], Ku.nnz
        self.n = n
        irn, icn = (Ku.row + 1).astype(np.int32), (Ku.col + 1).astype(np.int32)
        icntl, cntl = np.zeros(30, np.int32), np.zeros(5)
        lib.ma27id_(_ptr(icntl), _ptr(cntl))
        cntl[0] = pivtol
        info, ikeep = np.zeros(20, np.int32), np.zeros(3 * n, np.int32)
        iw, iw1 = np.zeros(4, np.int32), np.zeros(2 * n, np.int32)
        nsteps, iflag, ops = I(0), I(0), ctypes.c_double(0)
        lib.ma27ad_(ctypes.byref(I(n)), ctypes.byref(I(nz)), _ptr(irn), _ptr(icn), _ptr(iw), ctypes.byref(I(4)),
                    _ptr(ikeep), _ptr(iw1), ctypes.byref(nsteps), ctypes.byref(iflag), _ptr(icntl), _ptr(cntl),
                    _ptr(info), ctypes.byref(ops))
        assert info[0] == 0, info
        la, liw = int(info[4]), int(info[5])
        A = np.zeros(la)
        A[:nz] = Ku.data
        iw = np.zeros(liw, np.int32)
        maxfrt = I(0)
        lib.ma27bd_(ctypes.byref(I(n)), ctypes.byref(I(nz)), _ptr(irn), _ptr(icn), _ptr(A), ctypes.byref(I(la)),
                    _ptr(iw), ctypes.byref(I(liw)), _ptr(ikeep), ctypes.byref(nsteps), ctypes.byref(maxfrt),
                    _ptr(iw1), _ptr(icntl), _ptr(cntl), _ptr(info))
        self.iflag, self.negative = int(info[0]), int(info[14])
        self.perm = ikeep[:n].copy()
        self._args = (lib, A, la, iw, liw, maxfrt, iw1, nsteps, icntl)

    def solve(self, b):
        lib, A, la, iw, liw, maxfrt, iw1, nsteps, icntl = self._args
        r = np.array(b, dtype=float)
        W = np.zeros(max(maxfrt.value, 1))
        info = np.zeros(20, np.int32)
        lib.ma27cd_(ctypes.byref(I(self.n)), _ptr(A), ctypes.byref(I(la)), _ptr(iw), ctypes.byref(I(liw)), _ptr(W),
                    ctypes.byref(maxfrt), _ptr(r), _ptr(iw1), ctypes.byref(nsteps), _ptr(icntl), _ptr(info))
        assert info[0] == 0
        return r


def saddle(seed: int, n: int = 60, m: int = 25, shift: float = 0.0):
    """[H J'; J 0] with a random sparse indefinite H (its diagonal normal + shift) and a random
    sparse J of full row rank; the dual diagonal is stored as explicit zeros, as Ipopt does."""
    rng = np.random.default_rng(seed)
    H = sp.random(n, n, 0.05, random_state=seed)
    H = H + H.T + sp.diags(rng.normal(size=n) + shift)
    J = sp.random(m, n, 0.1, random_state=100 + seed) + sp.eye(m, n) * 0.5  # no empty rows
    K = sp.bmat([[H, J.T], [J, None]]).tocsc()
    zeros = sp.csc_matrix((np.zeros(n + m), (np.arange(n + m), np.arange(n + m))), shape=K.shape)
    return (K + zeros).tocsc(), rng


@pytest.mark.parametrize("seed", range(8))
def test_solution_and_inertia_match_dense_algebra(seed):
    K, rng = saddle(seed, shift=2.0 if seed % 2 else 0.0)
    f = Factor(K)
    assert f.iflag == 0
    eig = np.linalg.eigvalsh(K.toarray())
    assert f.negative == int((eig < 0).sum())
    b = rng.normal(size=K.shape[0])
    x = f.solve(b)
    np.testing.assert_allclose(K @ x, b, rtol=0, atol=1e-9 * np.linalg.norm(b))
    np.testing.assert_allclose(x, np.linalg.solve(K.toarray(), b), rtol=1e-7, atol=1e-9)


def test_a_dual_never_comes_before_its_primal_partner():
    """Two constraint rows on the same variable (a rank-one block once it is eliminated): the
    ordering pairs each dual with its own primal node, so no exact zero pivot appears."""
    H = sp.diags([2.0, 3.0, 5.0])
    J = sp.csr_matrix(np.array([[1.0, 1.0, 0.0], [1.0, 0.0, 1.0]]))
    K = sp.bmat([[H, J.T], [J, sp.csc_matrix((2, 2))]]).tocsc()
    K = (K + sp.csc_matrix((np.zeros(5), (np.arange(5), np.arange(5))), shape=K.shape)).tocsc()
    f = Factor(K)
    assert f.iflag == 0 and f.negative == 2
    b = np.arange(1.0, 6.0)
    np.testing.assert_allclose(f.solve(b), np.linalg.solve(K.toarray(), b), rtol=1e-12)


def test_a_singular_matrix_is_reported_singular():
    """Two identical constraint rows: K is singular; Ipopt must hear IFLAG = -5 (and then
    regularizes), not get a solution."""
    H = sp.diags([2.0, 3.0])
    J = sp.csr_matrix(np.array([[1.0, 1.0], [1.0, 1.0]]))
    K = sp.bmat([[H, J.T], [J, sp.csc_matrix((2, 2))]]).tocsc()
    K = (K + sp.csc_matrix((np.zeros(4), (np.arange(4), np.arange(4))), shape=K.shape)).tocsc()
    assert Factor(K).iflag == -5


def test_duplicates_are_summed_and_dense_columns_go_last():
    """Ipopt may pass an entry twice (summed); a column in most rows (a phase duration) is
    ordered last, so it adds one dense row to L instead of filling it."""
    n = 400
    main = sp.diags([4.0 * np.ones(n), np.ones(n - 1), np.ones(n - 1)], [0, 1, -1], format="lil")
    main[:, n - 1] = 0.5
    main[n - 1, :] = 0.5
    main[n - 1, n - 1] = 50.0
    K = sp.csc_matrix(main)
    Ku = sp.triu(K).tocoo()
    doubled = sp.coo_matrix((np.r_[Ku.data, Ku.data] / 2, (np.r_[Ku.row, Ku.row], np.r_[Ku.col, Ku.col])),
                            shape=K.shape)
    f = Factor(doubled)
    assert f.iflag == 0 and f.perm[-1] == n - 1
    b = np.ones(n)
    np.testing.assert_allclose(K @ f.solve(b), b, atol=1e-10)


def test_ipopt_solves_with_it_and_mumps_agrees(monkeypatch):
    """The same small NLP through Ipopt with either linear solver: the same optimum."""
    import casadi as ca

    x = ca.SX.sym("x", 3)
    nlp = {"x": x, "f": (x[0] - 1) ** 2 + (x[1] - 2) ** 2 - x[2] ** 2, "g": ca.vertcat(x[0] + x[1] + x[2], x[2])}
    values = {}
    for choice in ("ldl", "mumps"):
        monkeypatch.setenv("TESTBED_LINEAR_SOLVER", choice)
        opts = {"ipopt": {"print_level": 0, "sb": "yes", **kkt_solver_options()}, "print_time": False}
        res = ca.nlpsol("s", "ipopt", nlp, opts)(x0=[0, 0, 0.1], lbg=[1, -0.5], ubg=[1, 0.5])
        values[choice] = np.array(res["x"]).ravel()
    np.testing.assert_allclose(values["ldl"], values["mumps"], atol=1e-7)
    assert kkt_solver_options()["linear_solver"] == "mumps"  # the variable is read at each call


def test_an_unknown_linear_solver_is_refused(monkeypatch):
    from testbed.errors import RequestError

    monkeypatch.setenv("TESTBED_LINEAR_SOLVER", "pardiso")
    with pytest.raises(RequestError, match="TESTBED_LINEAR_SOLVER"):
        kkt_solver_options()
