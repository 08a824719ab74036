/* A sparse LDL^T factorization for Ipopt's KKT systems, behind MA27's calling convention.
 *
 * Ipopt loads a linear solver named "ma27" from the library given by its option `hsllib`.  This
 * file provides those four entry points (ma27id_, ma27ad_, ma27bd_, ma27cd_) over its own
 * factorization, so no HSL code is involved:
 *
 *   analysis (ma27ad_)       a minimum-degree ordering of the matrix graph, with two rules for
 *                            saddle-point matrices: a dual node (one of the trailing rows that are
 *                            an independent set: Ipopt's multipliers) is matched to a primal
 *                            neighbour of its own and eliminated only after it (a constrained
 *                            ordering after Bridson, so that its pivot is -j' H^-1 j rather than its
 *                            zero diagonal; two duals freed by one primal node would form a rank-one
 *                            block, a zero pivot), and dense nodes (a phase duration enters every
 *                            collocation row) go last;
 *   factorization (ma27bd_)  an up-looking LDL^T without pivoting (at the first factorization
 *                            after an analysis the elimination tree, the exact column counts and
 *                            the patterns of L's rows and columns; then, every time, one row of L
 *                            at a time, arithmetic only); a pivot
 *                            below CNTL(1) * 1e-6 times its row's largest entry, zero or NaN makes
 *                            the matrix "singular" (IFLAG = -5), and Ipopt then regularizes it
 *                            (delta_c, delta_w) as it does for MA27; INFO(15) is the number of
 *                            negative pivots, the inertia Ipopt checks;
 *   solve (ma27cd_)          the two triangular solves and the diagonal.
 *
 * Everything a later call needs is kept in the arrays Ipopt owns and passes back: the ordering
 * and the size of L in IKEEP, the factor's pattern in IW, its values in A (after the matrix
 * values, which Ipopt writes in the first NZ entries).  No global state: every Ipopt instance
 * in a process (and every forked worker) has its own.  Indices are 32-bit (Ipopt's ipindex).
 *
 * MUMPS does the same job through many tiny dense fronts: on the BSA's 1721-row KKT matrix it
 * takes 3.2 ms per factorization, this 0.2 ms (benchmarks/README.md).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef int ix;

enum { H_MAGIC, H_N, H_NNZL, H_PERM, H_LP, H_LI, H_LX, H_D, H_KEY, H_SIZE };
#define MAGIC 0x7e57bed
#define RELATIVE_PIVOT 1e-6

/* ---- a growable node adjacency list (the elimination graph) ---------------------------- */
typedef struct {
    ix *v;
    ix len, cap;
} list;

static int push(list *l, ix x) {
    if (l->len == l->cap) {
        ix cap = l->cap ? 2 * l->cap : 8;
        ix *v = (ix *)realloc(l->v, (size_t)cap * sizeof(ix));
        if (!v) return 0;
        l->v = v;
        l->cap = cap;
    }
    l->v[l->len++] = x;
    return 1;
}

static void drop(list *l, ix x) {
    for (ix i = 0; i < l->len; i++)
        if (l->v[i] == x) {
            l->v[i] = l->v[--l->len];
            return;
        }
}

/* ---- degree buckets (doubly linked, LIFO within a degree: deterministic) ---------------- */
typedef struct {
    ix *head, *next, *prev, *deg;
    ix min;
} buckets;

static void b_insert(buckets *b, ix v, ix d) {
    b->deg[v] = d;
    b->prev[v] = -1;
    b->next[v] = b->head[d];
    if (b->head[d] >= 0) b->prev[b->head[d]] = v;
    b->head[d] = v;
    if (d < b->min) b->min = d;
}

static void b_remove(buckets *b, ix v) {
    ix d = b->deg[v];
    if (b->prev[v] >= 0)
        b->next[b->prev[v]] = b->next[v];
    else
        b->head[d] = b->next[v];
    if (b->next[v] >= 0) b->prev[b->next[v]] = b->prev[v];
}

/* The original graph (off-diagonal, both directions, without duplicates) as CSR. */
static int graph(ix n, ix nz, const ix *irn, const ix *icn, ix **ptr_out, ix **adj_out) {
    ix *cnt = (ix *)calloc((size_t)n + 1, sizeof(ix));
    ix *mark = (ix *)malloc((size_t)n * sizeof(ix));
    if (!cnt || !mark) return 0;
    for (ix e = 0; e < nz; e++) {
        ix i = irn[e] - 1, j = icn[e] - 1;
        if (i != j) {
            cnt[i + 1]++;
            cnt[j + 1]++;
        }
    }
    for (ix i = 0; i < n; i++) cnt[i + 1] += cnt[i];
    ix *raw = (ix *)malloc((size_t)(cnt[n] > 0 ? cnt[n] : 1) * sizeof(ix));
    ix *fill = (ix *)malloc((size_t)n * sizeof(ix));
    if (!raw || !fill) return 0;
    memcpy(fill, cnt, (size_t)n * sizeof(ix));
    for (ix e = 0; e < nz; e++) {
        ix i = irn[e] - 1, j = icn[e] - 1;
        if (i != j) {
            raw[fill[i]++] = j;
            raw[fill[j]++] = i;
        }
    }
    /* remove duplicates in place */
    ix *ptr = (ix *)malloc((size_t)(n + 1) * sizeof(ix));
    if (!ptr) return 0;
    for (ix i = 0; i < n; i++) mark[i] = -1;
    ix out = 0;
    for (ix i = 0; i < n; i++) {
        ptr[i] = out;
        for (ix p = cnt[i]; p < cnt[i + 1]; p++) {
            ix j = raw[p];
            if (mark[j] != i) {
                mark[j] = i;
                raw[out++] = j;
            }
        }
    }
    ptr[n] = out;
    free(cnt);
    free(mark);
    free(fill);
    *ptr_out = ptr;
    *adj_out = raw;
    return 1;
}

/* Kuhn's augmenting path from dual u: a primal mate for u, displacing others along the path. */
static int augment(ix u, const ix *ptr, const ix *adj, ix first_dual, const char *dense, ix *mate, ix *seen,
                   ix stamp) {
    for (ix p = ptr[u]; p < ptr[u + 1]; p++) {
        ix x = adj[p];
        if (x >= first_dual || dense[x] || seen[x] == stamp) continue;
        seen[x] = stamp;
        if (mate[x] < 0 || augment(mate[x], ptr, adj, first_dual, dense, mate, seen, stamp)) {
            mate[x] = u;
            mate[u] = x;
            return 1;
        }
    }
    return 0;
}

/* A matching of the duals to distinct primal neighbours (mate[], -1 where unmatched): greedy
 * first, then augmenting paths for the rest; dense nodes are ordered last, so none is a mate. */
static int match(ix n, const ix *ptr, const ix *adj, ix first_dual, const char *dense, ix *mate) {
    ix *seen = (ix *)malloc((size_t)n * sizeof(ix));
    if (!seen) return 0;
    for (ix i = 0; i < n; i++) mate[i] = seen[i] = -1;
    for (ix u = first_dual; u < n; u++)
        for (ix p = ptr[u]; p < ptr[u + 1]; p++)
            if (adj[p] < first_dual && !dense[adj[p]] && mate[adj[p]] < 0) {
                mate[adj[p]] = u;
                mate[u] = adj[p];
                break;
            }
    for (ix u = first_dual; u < n; u++)
        if (mate[u] < 0 && !dense[u]) augment(u, ptr, adj, first_dual, dense, mate, seen, u);
    free(seen);
    return 1;
}

/* Minimum-degree order (perm[k] = the node eliminated k-th) with the dual and dense rules. */
static int order(ix n, const ix *ptr, const ix *adj, ix *perm) {
    /* duals: the longest trailing run of nodes with no edge among themselves */
    ix first_dual = 0;
    for (ix i = 0; i < n; i++)
        for (ix p = ptr[i]; p < ptr[i + 1]; p++) {
            ix lo = adj[p] < i ? adj[p] : i;
            if (lo + 1 > first_dual) first_dual = lo + 1;
        }
    double dense_deg = 10.0 * sqrt((double)n);
    if (dense_deg < 16) dense_deg = 16;
    char *dense = (char *)calloc((size_t)n, 1);
    char *eligible = (char *)malloc((size_t)n);
    char *done = (char *)calloc((size_t)n, 1);
    ix *mark = (ix *)malloc((size_t)n * sizeof(ix));
    list *g = (list *)calloc((size_t)n, sizeof(list));
    buckets b;
    b.min = n;
    b.head = (ix *)malloc((size_t)(n + 1) * sizeof(ix));
    b.next = (ix *)malloc((size_t)n * sizeof(ix));
    b.prev = (ix *)malloc((size_t)n * sizeof(ix));
    b.deg = (ix *)malloc((size_t)n * sizeof(ix));
    ix *mate = (ix *)malloc((size_t)n * sizeof(ix));
    if (!dense || !eligible || !done || !mark || !g || !b.head || !b.next || !b.prev || !b.deg || !mate) return 0;
    for (ix i = 0; i < n; i++) dense[i] = (ptr[i + 1] - ptr[i]) > dense_deg;
    if (!match(n, ptr, adj, first_dual, dense, mate)) return 0;
    for (ix i = 0; i < n; i++) {
        mark[i] = -1;
        eligible[i] = i < first_dual;
        if (dense[i]) continue;
        for (ix p = ptr[i]; p < ptr[i + 1]; p++)
            if (!dense[adj[p]] && !push(&g[i], adj[p])) return 0;
    }
    for (ix d = 0; d <= n; d++) b.head[d] = -1;
    /* insert in reverse so that equal degrees come out in index order */
    for (ix i = n - 1; i >= 0; i--)
        if (!dense[i] && eligible[i]) b_insert(&b, i, g[i].len);
    ix k = 0, stamp = 0, remaining = 0;
    for (ix i = 0; i < n; i++) remaining += !dense[i];
    while (remaining > 0) {
        while (b.min <= n && b.head[b.min] < 0) b.min++;
        if (b.min > n) { /* only isolated duals are left: take them all */
            for (ix i = 0; i < n; i++)
                if (!dense[i] && !done[i] && !eligible[i]) {
                    eligible[i] = 1;
                    b_insert(&b, i, g[i].len);
                }
            continue;
        }
        ix v = b.head[b.min];
        b_remove(&b, v);
        done[v] = 1;
        perm[k++] = v;
        remaining--;
        list *lv = &g[v];
        /* a matched dual waits for its mate: after a primal node, at most its own dual is freed
         * (two duals freed by one primal node would make a rank-one block, a zero pivot) */
        if (v < first_dual && mate[v] >= 0 && !eligible[mate[v]] && !dense[mate[v]]) {
            eligible[mate[v]] = 1;
            b_insert(&b, mate[v], g[mate[v]].len);
        }
        for (ix a = 0; a < lv->len; a++) {
            ix u = lv->v[a];
            list *lu = &g[u];
            drop(lu, v);
            stamp++;
            for (ix q = 0; q < lu->len; q++) mark[lu->v[q]] = stamp;
            mark[u] = stamp;
            for (ix q = 0; q < lv->len; q++) {
                ix w = lv->v[q];
                if (mark[w] != stamp) {
                    mark[w] = stamp;
                    if (!push(lu, w)) return 0;
                }
            }
            if (eligible[u]) {
                b_remove(&b, u);
                b_insert(&b, u, lu->len);
            } else if (mate[u] < 0) { /* an unmatched dual: after any neighbour */
                eligible[u] = 1;
                b_insert(&b, u, lu->len);
            }
        }
        free(lv->v);
        lv->v = NULL;
        lv->len = lv->cap = 0;
    }
    for (ix i = 0; i < n; i++)
        if (dense[i]) perm[k++] = i;
    for (ix i = 0; i < n; i++) free(g[i].v);
    free(g);
    free(dense);
    free(eligible);
    free(done);
    free(mark);
    free(mate);
    free(b.head);
    free(b.next);
    free(b.prev);
    free(b.deg);
    return 1;
}

/* Elimination tree and column counts of L for the permuted pattern (upper CSC: Ap, Ar). */
static ix symbolic(ix n, const ix *Ap, const ix *Ar, ix *parent, ix *lnz, ix *flag) {
    for (ix k = 0; k < n; k++) {
        parent[k] = -1;
        flag[k] = k;
        lnz[k] = 0;
        for (ix p = Ap[k]; p < Ap[k + 1]; p++) {
            ix i = Ar[p];
            if (i < k)
                for (; flag[i] != k; i = parent[i]) {
                    if (parent[i] == -1) parent[i] = k;
                    lnz[i]++;
                    flag[i] = k;
                }
        }
    }
    ix total = 0;
    for (ix k = 0; k < n; k++) total += lnz[k];
    return total;
}

/* The permuted matrix's upper triangle by columns: column max(pi, pj), row min(pi, pj), and
 * which input entry each came from (duplicates kept: they are summed in the factorization). */
static void permuted(ix n, ix nz, const ix *irn, const ix *icn, const ix *iperm, ix *Ap, ix *Ar, ix *Ae) {
    for (ix k = 0; k <= n; k++) Ap[k] = 0;
    for (ix e = 0; e < nz; e++) {
        ix a = iperm[irn[e] - 1], c = iperm[icn[e] - 1];
        Ap[(a > c ? a : c) + 1]++;
    }
    for (ix k = 0; k < n; k++) Ap[k + 1] += Ap[k];
    for (ix e = 0; e < nz; e++) {
        ix a = iperm[irn[e] - 1], c = iperm[icn[e] - 1];
        ix col = a > c ? a : c, p = Ap[col]++;
        Ar[p] = a < c ? a : c;
        Ae[p] = e;
    }
    for (ix k = n; k > 0; k--) Ap[k] = Ap[k - 1];
    Ap[0] = 0;
}

static ix need_iw(ix n, ix nz, ix nnzl) {
    return H_SIZE + n + (n + 1) + nnzl + 4 * n + (n + 1) + 2 * nz + (n + 1) + nnzl + 8;
}
static ix need_a(ix n, ix nz, ix nnzl) { return nz + nnzl + 3 * n + 8; }

/* Counts the analyses in this process: ma27bd_ finds the matrix's permuted pattern and
 * elimination tree in IW from its previous call when the key there is this analysis's. */
static ix analyses = 0;

void ma27id_(ix *icntl, double *cntl) {
    for (int i = 0; i < 30; i++) icntl[i] = 0;
    for (int i = 0; i < 5; i++) cntl[i] = 0.0;
    cntl[0] = 1e-8;
}

void ma27ad_(ix *N, ix *NZ, const ix *irn, const ix *icn, ix *iw, ix *liw, ix *ikeep, ix *iw1, ix *nsteps,
             ix *iflag, ix *icntl, double *cntl, ix *info, double *ops) {
    (void)iw; (void)liw; (void)iw1; (void)iflag; (void)icntl; (void)cntl;
    ix n = *N, nz = *NZ;
    for (int i = 0; i < 20; i++) info[i] = 0;
    *ops = 0.0;
    *nsteps = 1;
    for (ix e = 0; e < nz; e++)
        if (irn[e] < 1 || irn[e] > n || icn[e] < 1 || icn[e] > n) {
            info[0] = 1;
            info[1] = e + 1;
            return;
        }
    ix *ptr = NULL, *adj = NULL;
    ix *perm = ikeep, *iperm = ikeep + n;
    if (!graph(n, nz, irn, icn, &ptr, &adj) || !order(n, ptr, adj, perm)) {
        info[0] = -3;
        info[1] = 0;
        return;
    }
    for (ix k = 0; k < n; k++) iperm[perm[k]] = k;
    ix *Ap = (ix *)malloc((size_t)(n + 1) * sizeof(ix));
    ix *Ar = (ix *)malloc((size_t)(nz > 0 ? nz : 1) * sizeof(ix));
    ix *Ae = (ix *)malloc((size_t)(nz > 0 ? nz : 1) * sizeof(ix));
    ix *work = (ix *)malloc((size_t)(3 * n + 1) * sizeof(ix));
    if (!Ap || !Ar || !Ae || !work) {
        info[0] = -3;
        return;
    }
    permuted(n, nz, irn, icn, iperm, Ap, Ar, Ae);
    ix nnzl = symbolic(n, Ap, Ar, work, work + n, work + 2 * n);
    ikeep[2 * n] = nnzl; /* n >= 1, so 3n > 2n */
    if (n >= 2) ikeep[2 * n + 1] = ++analyses; /* the key of the structure ma27bd_ keeps in IW */
    info[4] = need_a(n, nz, nnzl);
    info[5] = need_iw(n, nz, nnzl);
    free(Ap);
    free(Ar);
    free(Ae);
    free(work);
    free(ptr);
    free(adj);
}

void ma27bd_(ix *N, ix *NZ, const ix *irn, const ix *icn, double *A, ix *la, ix *iw, ix *liw, ix *ikeep,
             ix *nsteps, ix *maxfrt, ix *iw1, ix *icntl, double *cntl, ix *info) {
    (void)nsteps; (void)iw1; (void)icntl;
    ix n = *N, nz = *NZ;
    for (int i = 0; i < 20; i++) info[i] = 0;
    ix *perm = ikeep, *iperm = ikeep + n;
    ix nnzl = ikeep[2 * n];
    if (*liw < need_iw(n, nz, nnzl)) {
        info[0] = -3;
        info[1] = need_iw(n, nz, nnzl);
        return;
    }
    if (*la < need_a(n, nz, nnzl)) {
        info[0] = -4;
        info[1] = need_a(n, nz, nnzl);
        return;
    }
    /* integer layout */
    ix *h = iw, *P = iw + H_SIZE, *Lp = P + n, *Li = Lp + n + 1, *parent = Li + nnzl, *lnz = parent + n,
       *flag = lnz + n, *pattern = flag + n, *Ap = pattern + n, *Ar = Ap + n + 1, *Ae = Ar + nz,
       *Rp = Ae + nz, *Ri = Rp + n + 1;
    /* double layout: the input values stay in A[0, nz) */
    double *Lx = A + nz, *D = Lx + nnzl, *Y = D + n, *rowmax = Y + n;
    ix key = n >= 2 ? ikeep[2 * n + 1] : 0;
    int cached = key != 0 && h[H_MAGIC] == MAGIC && h[H_N] == n && h[H_NNZL] == nnzl && h[H_KEY] == key;
    if (!cached) { /* the first factorization after an analysis: pattern, tree and column counts */
        h[H_MAGIC] = 0;
        memcpy(P, perm, (size_t)n * sizeof(ix));
        permuted(n, nz, irn, icn, iperm, Ap, Ar, Ae);
        if (symbolic(n, Ap, Ar, parent, lnz, flag) != nnzl) {
            info[0] = -1; /* the structure changed since the analysis */
            return;
        }
        Lp[0] = 0;
        for (ix k = 0; k < n; k++) Lp[k + 1] = Lp[k] + lnz[k];
        /* the pattern of every row of L (Ri, in the order its entries are computed: a topological
         * order of the elimination tree's reach) and of every column (Li): both depend on the
         * structure only, so later factorizations do arithmetic alone */
        ix q = 0;
        Rp[0] = 0;
        for (ix k = 0; k < n; k++) {
            ix top = n;
            flag[k] = k;
            lnz[k] = 0;
            for (ix p = Ap[k]; p < Ap[k + 1]; p++) {
                ix i = Ar[p];
                if (i < k) {
                    ix len = 0;
                    for (; flag[i] != k; i = parent[i]) {
                        pattern[len++] = i;
                        flag[i] = k;
                    }
                    while (len > 0) pattern[--top] = pattern[--len];
                }
            }
            for (; top < n; top++) {
                ix i = pattern[top];
                Ri[q++] = i;
                Li[Lp[i] + lnz[i]++] = k;
            }
            Rp[k + 1] = q;
        }
        h[H_N] = n;
        h[H_NNZL] = nnzl;
        h[H_PERM] = H_SIZE;
        h[H_LP] = H_SIZE + n;
        h[H_LI] = H_SIZE + 2 * n + 1;
        h[H_LX] = nz;
        h[H_D] = nz + nnzl;
        h[H_KEY] = key;
        h[H_MAGIC] = MAGIC;
    }
    for (ix k = 0; k < n; k++) {
        Y[k] = 0.0;
        rowmax[k] = 0.0;
    }
    for (ix e = 0; e < nz; e++) {
        double a = fabs(A[e]);
        ix r = iperm[irn[e] - 1], c = iperm[icn[e] - 1];
        if (a > rowmax[r]) rowmax[r] = a;
        if (a > rowmax[c]) rowmax[c] = a;
    }
    double rel = (cntl[0] > 0 ? cntl[0] : 1e-8) * RELATIVE_PIVOT;
    ix negative = 0;
    for (ix k = 0; k < n; k++) {
        lnz[k] = 0; /* column k's entries so far (rows after k add them) */
        for (ix p = Ap[k]; p < Ap[k + 1]; p++) Y[Ar[p]] += A[Ae[p]];
        double d = Y[k];
        Y[k] = 0.0;
        for (ix q = Rp[k]; q < Rp[k + 1]; q++) {
            ix i = Ri[q];
            double yi = Y[i];
            Y[i] = 0.0;
            ix end = Lp[i] + lnz[i];
            for (ix p = Lp[i]; p < end; p++) Y[Li[p]] -= Lx[p] * yi;
            double l = yi / D[i];
            d -= l * yi;
            Lx[end] = l;
            lnz[i]++;
        }
        double scale = rowmax[k] > 0 ? rowmax[k] : 1.0;
        if (!(fabs(d) > rel * scale)) { /* zero, tiny or NaN: singular for Ipopt */
            for (ix i = 0; i < n; i++) Y[i] = 0.0;
            info[0] = -5;
            info[1] = k + 1;
            return;
        }
        D[k] = d;
        negative += d < 0;
    }
    *maxfrt = n > 0 ? n : 1;
    info[8] = nnzl + n;
    info[9] = need_iw(n, nz, nnzl);
    info[14] = negative;
}

void ma27cd_(ix *N, double *A, ix *la, ix *iw, ix *liw, double *W, ix *maxfrt, double *rhs, ix *iw1,
             ix *nsteps, ix *icntl, ix *info) {
    (void)la; (void)liw; (void)maxfrt; (void)iw1; (void)nsteps; (void)icntl;
    ix n = *N;
    for (int i = 0; i < 20; i++) info[i] = 0;
    if (iw[H_MAGIC] != MAGIC || iw[H_N] != n) {
        info[0] = -1;
        return;
    }
    const ix *P = iw + iw[H_PERM], *Lp = iw + iw[H_LP], *Li = iw + iw[H_LI];
    const double *Lx = A + iw[H_LX], *D = A + iw[H_D];
    for (ix k = 0; k < n; k++) W[k] = rhs[P[k]];
    for (ix j = 0; j < n; j++) {
        double wj = W[j];
        for (ix p = Lp[j]; p < Lp[j + 1]; p++) W[Li[p]] -= Lx[p] * wj;
    }
    for (ix j = 0; j < n; j++) W[j] /= D[j];
    for (ix j = n - 1; j >= 0; j--) {
        double s = W[j];
        for (ix p = Lp[j]; p < Lp[j + 1]; p++) s -= Lx[p] * W[Li[p]];
        W[j] = s;
    }
    for (ix k = 0; k < n; k++) rhs[P[k]] = W[k];
}

#ifdef TESTBED_PYTHON_MODULE
/* Built by setup.py as the module testbed.optimal._kkt: importable (its __file__ is the library
 * Ipopt loads), with nothing to call from Python. */
#include <Python.h>

static struct PyModuleDef kkt_module = {
    PyModuleDef_HEAD_INIT, "_kkt",
    "testbed's KKT factorization for Ipopt (MA27's calling convention): see testbed/optimal/kkt.c.", -1, NULL,
    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__kkt(void) { return PyModule_Create(&kkt_module); }
#endif
