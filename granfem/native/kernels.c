/* granfem's native kernels: the hop sets of Fig. 2 and the per-patch solves of Section 3.
 *
 * Built by scripts/install.sh into granfem/native/_kernels.so (gcc, LAPACK/BLAS of the
 * machine) and called through ctypes by granfem.native: loading it costs milliseconds,
 * where a JIT's import and cache load cost a sub-assembly run a few tenths of a second.
 * The algorithms are documented in granfem/model/neighbourhood.py (hop sets) and
 * granfem/solvers/patches.py (patch solves); this file follows them line by line.
 *
 * Arrays are C-ordered. CSR: row pointers and column indices are int32 (PETSc's index
 * type here), values double. Node sets, pointers and counts are int64.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

typedef int32_t csr_t;

/* LAPACK / BLAS (Fortran symbols). */
extern void dpotrf_(const char *uplo, const int *n, double *a, const int *lda, int *info);
extern void dpotri_(const char *uplo, const int *n, double *a, const int *lda, int *info);
extern void dsyev_(const char *jobz, const char *uplo, const int *n, double *a,
                   const int *lda, double *w, double *work, const int *lwork, int *info);
extern void dgemm_(const char *ta, const char *tb, const int *m, const int *n, const int *k,
                   const double *alpha, const double *a, const int *lda, const double *b,
                   const int *ldb, const double *beta, double *c, const int *ldc);

enum { MODE_CHOLESKY = 0, MODE_PINV = 1, MODE_EIGENVALUES = 2, MODE_RINGS = 3 };
enum { ST_CHOLESKY = 0, ST_FALLBACK = 1, ST_FLOATING = 2, ST_PINV = 3 };

/* ---------------------------------------------------------------------------------------
 * Hop sets: breadth-first search to `order` hops from each source. Inner nodes (fewer than
 * `order` hops) go to nodes/hops in BFS order (source first); n_outer counts the nodes
 * exactly `order` hops away. Returns the total number of inner nodes; when it exceeds
 * `capacity` nothing beyond capacity is written and the caller calls again with more.
 */
int64_t hop_sets(int64_t n, const int64_t *indptr, const int64_t *indices, int64_t n_src,
                 const int64_t *sources, int64_t order, int64_t capacity, int64_t *ptr,
                 int64_t *nodes, int64_t *hops, int64_t *n_outer)
{
    int64_t *stamp = malloc(n * sizeof(int64_t));
    int64_t *dist = malloc(n * sizeof(int64_t));
    int64_t *queue = malloc(n * sizeof(int64_t));
    for (int64_t v = 0; v < n; v++) stamp[v] = -1;
    int64_t total = 0;
    ptr[0] = 0;
    for (int64_t i = 0; i < n_src; i++) {
        int64_t p = sources[i], head = 0, tail = 1, inner = 0, outer = 0;
        queue[0] = p;
        stamp[p] = i;
        dist[p] = 0;
        while (head < tail) {
            int64_t v = queue[head++];
            if (dist[v] >= order) { outer++; continue; }
            inner++;
            for (int64_t k = indptr[v]; k < indptr[v + 1]; k++) {
                int64_t u = indices[k];
                if (stamp[u] != i) {
                    stamp[u] = i;
                    dist[u] = dist[v] + 1;
                    queue[tail++] = u;
                }
            }
        }
        n_outer[i] = outer;
        if (total + inner <= capacity)  /* distances never decrease along the queue */
            for (int64_t j = 0; j < inner; j++) {
                nodes[total + j] = queue[j];
                hops[total + j] = dist[queue[j]];
            }
        total += inner;
        ptr[i + 1] = total;
    }
    free(stamp); free(dist); free(queue);
    return total;
}

/* ---------------------------------------------------------------------------------------
 * One patch: its dense matrix a (n x n) and loads b (nl x n) gathered from the union CSR,
 * nodes in reverse BFS order (the centre takes the last d rows). `where` maps union node ->
 * patch position (-1 elsewhere; the sentinel node n_union is never in a patch).
 */
static void gather(int64_t s, int64_t k, int64_t d, const int64_t *nodes, int64_t *where,
                   const csr_t *a_ptr, const csr_t *a_idx, const double *a_val,
                   const double *rhs, int64_t nl, int64_t n_rhs, double *a, double *b)
{
    int64_t n = k * d;
    memset(a, 0, n * n * sizeof(double));
    for (int64_t j = 0; j < k; j++) where[nodes[s + j]] = k - 1 - j;
    for (int64_t j = 0; j < k; j++) {
        int64_t jpos = k - 1 - j;
        for (int64_t c = 0; c < d; c++) {
            int64_t row = nodes[s + j] * d + c;
            for (csr_t z = a_ptr[row]; z < a_ptr[row + 1]; z++) {
                int64_t col = a_idx[z];
                int64_t jj = where[col / d];
                if (jj >= 0) a[(jpos * d + c) * n + jj * d + col % d] = a_val[z];
            }
            for (int64_t load = 0; load < nl; load++)
                b[load * n + jpos * d + c] = rhs[load * n_rhs + row];
        }
    }
    for (int64_t j = 0; j < k; j++) where[nodes[s + j]] = -1;
}

/* U^T U = A in the upper triangle of the C-ordered a (LAPACK 'L' on the transpose). */
static int cholesky(double *a, int n)
{
    int info = 0;
    dpotrf_("L", &n, a, &n, &info);
    return info;
}

/* The last d unknowns of U^T U x = b for each load: forward sweep over all rows, back
 * substitution over the last d rows only. */
static void centre_solve(const double *u, double *b, int64_t n, int64_t nl, int64_t d,
                         double *out)
{
    for (int64_t load = 0; load < nl; load++) {
        double *y = b + load * n;
        for (int64_t i = 0; i < n; i++) {
            y[i] /= u[i * n + i];
            double yi = y[i];
            const double *ui = u + i * n;
            for (int64_t j = i + 1; j < n; j++) y[j] -= ui[j] * yi;
        }
        for (int64_t i = n - 1; i > n - d - 1; i--) {
            double acc = y[i];
            for (int64_t j = i + 1; j < n; j++) acc -= u[i * n + j] * y[j];
            y[i] = acc / u[i * n + i];
        }
        for (int64_t c = 0; c < d; c++) out[load * d + c] = y[n - d + c];
    }
}

/* Eigen-decomposition of the symmetric a (overwritten by the eigenvectors, column-major:
 * vector j is a[j*n : (j+1)*n]) and w ascending. Returns LAPACK's info. */
static int eigh(double *a, int n, double *w)
{
    int info = 0, lwork = -1;
    double query;
    dsyev_("V", "L", &n, a, &n, w, &query, &lwork, &info);
    lwork = (int)query;
    double *work = malloc((size_t)lwork * sizeof(double));
    dsyev_("V", "L", &n, a, &n, w, work, &lwork, &info);
    free(work);
    return info;
}

/* Centre of the pseudo-inverse solution over |lambda| > rcond max|lambda|; returns the
 * number discarded and the extreme eigenvalues. a is destroyed. */
static int64_t pinv_centre(double *a, const double *b, int64_t n, int64_t nl, int64_t d,
                           double rcond, double *out, double *lam_max, double *lam_min,
                           double *w)
{
    if (eigh(a, (int)n, w) != 0) { *lam_max = NAN; *lam_min = NAN; return n; }
    double top = fmax(fabs(w[0]), fabs(w[n - 1])), cut = rcond * top;
    int64_t discarded = 0;
    for (int64_t j = 0; j < n; j++) {
        if (fabs(w[j]) <= cut) { discarded++; continue; }
        const double *v = a + j * n;
        for (int64_t load = 0; load < nl; load++) {
            double proj = 0.0;
            for (int64_t r = 0; r < n; r++) proj += v[r] * b[load * n + r];
            proj /= w[j];
            for (int64_t c = 0; c < d; c++) out[load * d + c] += v[n - d + c] * proj;
        }
    }
    *lam_max = w[n - 1];
    *lam_min = w[0];
    return discarded;
}

/* Block Cholesky elimination of a patch that is block tridiagonal by rings (outermost
 * ring first, the centre last; bounds[0..nb] are the ring blocks' row offsets), leaving
 * the centre's d x d system. Returns 0, or 1 if a block is not positive definite. */
static int ring_solve(double *a, double *b, int64_t n, int64_t nl, const int64_t *bounds,
                      int64_t nb, int64_t d, double *out, double *sblk, double *wbuf)
{
    const double one = 1.0, minus = -1.0;
    for (int64_t blk = 0; blk < nb; blk++) {
        int64_t r0 = bounds[blk], r1 = bounds[blk + 1], nk = r1 - r0;
        for (int64_t i = 0; i < nk; i++)
            memcpy(sblk + i * nk, a + (r0 + i) * n + r0, nk * sizeof(double));
        if (cholesky(sblk, (int)nk) != 0) return 1;
        for (int64_t load = 0; load < nl; load++) {  /* y = U^-T b_k */
            double *y = b + load * n + r0;
            for (int64_t i = 0; i < nk; i++) {
                y[i] /= sblk[i * nk + i];
                double yi = y[i];
                for (int64_t j = i + 1; j < nk; j++) y[j] -= sblk[i * nk + j] * yi;
            }
        }
        if (blk == nb - 1) {  /* the centre: back substitution U x = y */
            for (int64_t load = 0; load < nl; load++) {
                double *y = b + load * n + r0;
                for (int64_t i = nk - 1; i >= 0; i--) {
                    double acc = y[i];
                    for (int64_t j = i + 1; j < nk; j++) acc -= sblk[i * nk + j] * y[j];
                    y[i] = acc / sblk[i * nk + i];
                }
                for (int64_t c = 0; c < d; c++) out[load * d + c] = y[nk - d + c];
            }
            return 0;
        }
        int64_t c0 = r1, c1 = bounds[blk + 2], nn = c1 - c0;
        for (int64_t i = 0; i < nk; i++)  /* W = U^-T A_(k, k+1), by rows of U */
            memcpy(wbuf + i * nn, a + (r0 + i) * n + c0, nn * sizeof(double));
        for (int64_t i = 0; i < nk; i++) {
            double inv = 1.0 / sblk[i * nk + i];
            double *wi = wbuf + i * nn;
            for (int64_t j = 0; j < nn; j++) wi[j] *= inv;
            for (int64_t l = i + 1; l < nk; l++) {
                double f = sblk[i * nk + l];
                if (f != 0.0) {
                    double *wl = wbuf + l * nn;
                    for (int64_t j = 0; j < nn; j++) wl[j] -= f * wi[j];
                }
            }
        }
        /* A_(k+1,k+1) -= W^T W: in column-major terms C(nn x nn, ld n) -= W' W with W'
         * the (nn x nk) column-major view of the row-major W */
        int inn = (int)nn, ink = (int)nk, ld = (int)n;
        dgemm_("N", "T", &inn, &inn, &ink, &minus, wbuf, &inn, wbuf, &inn, &one,
               a + c0 * n + c0, &ld);
        for (int64_t load = 0; load < nl; load++) {  /* b_(k+1) -= W^T y */
            const double *y = b + load * n + r0;
            double *bn = b + load * n + c0;
            for (int64_t i = 0; i < nk; i++) {
                double yi = y[i];
                const double *wi = wbuf + i * nn;
                for (int64_t j = 0; j < nn; j++) bn[j] -= wi[j] * yi;
            }
        }
    }
    return 0;
}

/* The inner nodes of the largest patch (ptr: CSR pointers of the patches' node sets). */
static int64_t largest_patch(int64_t n_patches, const int64_t *ptr)
{
    int64_t kmax = 0;
    for (int64_t i = 0; i < n_patches; i++)
        if (ptr[i + 1] - ptr[i] > kmax) kmax = ptr[i + 1] - ptr[i];
    return kmax;
}

/* ---------------------------------------------------------------------------------------
 * Every patch as `mode` says (MODE_*); status gets each patch's ST_*. out (n_patches, nl, d)
 * gets the centres' fluctuations; discarded, lam_max, lam_min the pseudo-inverse's (or the
 * eigenvalue pass's) figures.
 */
void solve_patches(int64_t n_patches, const int64_t *ptr, const int64_t *nodes,
                   const int64_t *hops, const int64_t *n_outer, int64_t d, int64_t n_union,
                   const csr_t *a_ptr, const csr_t *a_idx, const double *a_val,
                   const double *rhs, int64_t nl, int64_t mode, double rcond, double *out,
                   int64_t *status, int64_t *discarded, double *lam_max, double *lam_min,
                   int64_t ring_min)
{
    int64_t n_rhs = n_union * d, kmax = largest_patch(n_patches, ptr);
    int64_t nmax = kmax * d;
    int64_t *where = malloc((n_union + 1) * sizeof(int64_t));
    for (int64_t v = 0; v <= n_union; v++) where[v] = -1;
    double *a = malloc((nmax * nmax + 1) * sizeof(double));
    double *b = malloc((nl * nmax + 1) * sizeof(double));
    double *w = malloc((nmax + 1) * sizeof(double));
    double *sblk = malloc((nmax * nmax + 1) * sizeof(double));
    double *wbuf = malloc((nmax * nmax + 1) * sizeof(double));
    int64_t *bounds = malloc((kmax + 2) * sizeof(int64_t));
    for (int64_t i = 0; i < n_patches; i++) {
        int64_t s = ptr[i], k = ptr[i + 1] - s, n = k * d;
        double *oi = out + i * nl * d;
        memset(oi, 0, nl * d * sizeof(double));
        gather(s, k, d, nodes, where, a_ptr, a_idx, a_val, rhs, nl, n_rhs, a, b);
        if (mode == MODE_EIGENVALUES) {
            int info = 0, lwork = (int)(3 * nmax + 1), ni = (int)n;
            dsyev_("N", "L", &ni, a, &ni, w, sblk, &lwork, &info);  /* values only */
            lam_max[i] = info == 0 ? w[n - 1] : NAN;
            lam_min[i] = info == 0 ? w[0] : NAN;
            continue;
        }
        if (mode == MODE_PINV || n_outer[i] == 0) {
            discarded[i] = pinv_centre(a, b, n, nl, d, rcond, oi, &lam_max[i], &lam_min[i], w);
            status[i] = n_outer[i] > 0 ? ST_PINV : ST_FLOATING;
            continue;
        }
        int failed;
        if (mode == MODE_RINGS && n >= ring_min) {
            int64_t nb = 0;
            bounds[0] = 0;
            for (int64_t pos = 1; pos < k; pos++)
                if (hops[s + k - 1 - pos] != hops[s + k - pos]) bounds[++nb] = pos * d;
            bounds[++nb] = n;
            failed = ring_solve(a, b, n, nl, bounds, nb, d, oi, sblk, wbuf) != 0;
        } else {
            failed = cholesky(a, (int)n) != 0;
            if (!failed) centre_solve(a, b, n, nl, d, oi);
        }
        if (failed) {  /* not positive definite: a floppy patch */
            memset(oi, 0, nl * d * sizeof(double));
            gather(s, k, d, nodes, where, a_ptr, a_idx, a_val, rhs, nl, n_rhs, a, b);
            discarded[i] = pinv_centre(a, b, n, nl, d, rcond, oi, &lam_max[i], &lam_min[i], w);
            status[i] = ST_FALLBACK;
            continue;
        }
        status[i] = ST_CHOLESKY;
    }
    free(where); free(a); free(b); free(w); free(sblk); free(wbuf); free(bounds);
}

/* U^T U = A for a C-ordered n x n array (U in the upper triangle); LAPACK's info. The
 * one entry to dpotrf, exported for its test against numpy. */
int cholesky_upper(double *a, int64_t n) { return cholesky(a, (int)n); }

/* The dense matrix of patch i (for the eigenmode of the worst one), into a (n x n). */
void patch_matrix(const int64_t *ptr, const int64_t *nodes, int64_t d, int64_t n_union,
                  const csr_t *a_ptr, const csr_t *a_idx, const double *a_val, int64_t i,
                  double *a)
{
    int64_t s = ptr[i], k = ptr[i + 1] - s;
    int64_t *where = malloc((n_union + 1) * sizeof(int64_t));
    for (int64_t v = 0; v <= n_union; v++) where[v] = -1;
    double *b = calloc(k * d, sizeof(double));
    double *rhs = calloc(n_union * d + 1, sizeof(double));
    gather(s, k, d, nodes, where, a_ptr, a_idx, a_val, rhs, 1, n_union * d, a, b);
    free(where); free(b); free(rhs);
}

/* ---------------------------------------------------------------------------------------
 * Factorise once, apply many: the order-m patches as an overlapping Schwarz operator
 * (granfem.solvers.schwarz, docs/refined.md). factor_patches stores, per patch i at
 * store[offsets[i]]:
 *  - SCHWARZ_ADDITIVE: the n(n+1)/2 entries of a packed row-major upper triangle (row r
 *    holds columns r..n-1) of the patch inverse: A^-1 from its Cholesky factor (status
 *    ST_CHOLESKY; LAPACK dpotri), or the pseudo-inverse A^+ (ST_FALLBACK, ST_FLOATING,
 *    ST_PINV; eigenvalues |lambda| <= rcond max|lambda| discarded), as solve_patches
 *    decides. Applying it is one pass over the packed rows (half the memory traffic of
 *    the two triangular sweeps with U, measured 2026-12-18: docs/refined.md);
 *  - SCHWARZ_RESTRICTED: the centre's d rows of A^-1 (or A^+), d x n row-major: all the
 *    sub-assembly prediction keeps of a patch solve.
 * Patch positions are those of gather (reverse BFS order, the centre last).
 */
enum { SCHWARZ_ADDITIVE = 0, SCHWARZ_RESTRICTED = 1 };

static int64_t packed_at(int64_t n, int64_t r) { return r * n - r * (r - 1) / 2; }

/* x = A^-1 y in place, A = U^T U, U packed row-major upper. */
static void packed_cholesky_solve(const double *u, int64_t n, double *y)
{
    for (int64_t i = 0; i < n; i++) {  /* U^T t = y: column i of U^T is row i of U */
        const double *ui = u + packed_at(n, i);
        y[i] /= ui[0];
        double yi = y[i];
        for (int64_t j = i + 1; j < n; j++) y[j] -= ui[j - i] * yi;
    }
    for (int64_t i = n - 1; i >= 0; i--) {  /* U x = t */
        const double *ui = u + packed_at(n, i);
        double acc = y[i];
        for (int64_t j = i + 1; j < n; j++) acc -= ui[j - i] * y[j];
        y[i] = acc / ui[0];
    }
}

/* x = P y for the symmetric P stored packed upper. */
static void packed_symmetric_product(const double *p, int64_t n, const double *y, double *x)
{
    for (int64_t i = 0; i < n; i++) x[i] = 0.0;
    for (int64_t i = 0; i < n; i++) {
        const double *pi = p + packed_at(n, i);
        double acc = pi[0] * y[i], yi = y[i];
        for (int64_t j = i + 1; j < n; j++) {
            acc += pi[j - i] * y[j];
            x[j] += pi[j - i] * yi;
        }
        x[i] += acc;
    }
}

/* The pseudo-inverse (entries (r, s) for rows r0 <= r < n, all s) from the eigenvectors in
 * a (column-major, as eigh leaves them) and the eigenvalues w: row-major into p with row
 * stride n (packed upper when `packed`). Returns the number of eigenvalues discarded. */
static int64_t pinv_rows(const double *a, const double *w, int64_t n, int64_t r0,
                         double rcond, int packed, double *p)
{
    double top = fmax(fabs(w[0]), fabs(w[n - 1])), cut = rcond * top;
    int64_t discarded = 0;
    for (int64_t j = 0; j < n; j++) if (fabs(w[j]) <= cut) discarded++;
    for (int64_t r = r0; r < n; r++) {
        double *row = packed ? p + packed_at(n, r) - r : p + (r - r0) * n;
        for (int64_t s = packed ? r : 0; s < n; s++) {
            double acc = 0.0;
            for (int64_t j = 0; j < n; j++)
                if (fabs(w[j]) > cut) acc += a[j * n + r] * a[j * n + s] / w[j];
            row[s] = acc;
        }
    }
    return discarded;
}

void factor_patches(int64_t n_patches, const int64_t *ptr, const int64_t *nodes,
                    const int64_t *n_outer, int64_t d, int64_t n_union, const csr_t *a_ptr,
                    const csr_t *a_idx, const double *a_val, int64_t variant, int64_t pinv,
                    double rcond, const int64_t *offsets, double *store, int64_t *status,
                    int64_t *discarded)
{
    int64_t kmax = largest_patch(n_patches, ptr);
    int64_t nmax = kmax * d;
    int64_t *where = malloc((n_union + 1) * sizeof(int64_t));
    for (int64_t v = 0; v <= n_union; v++) where[v] = -1;
    double *a = malloc((nmax * nmax + 1) * sizeof(double));
    double *w = malloc((nmax + 1) * sizeof(double));
    double *y = malloc((nmax + 1) * sizeof(double));
    double dummy = 0.0;
    for (int64_t i = 0; i < n_patches; i++) {
        int64_t s = ptr[i], k = ptr[i + 1] - s, n = k * d;
        double *dst = store + offsets[i];
        discarded[i] = 0;
        gather(s, k, d, nodes, where, a_ptr, a_idx, a_val, &dummy, 0, 0, a, y);
        int use_pinv = pinv || n_outer[i] == 0;
        if (!use_pinv && cholesky(a, (int)n) == 0) {
            status[i] = ST_CHOLESKY;
            if (variant == SCHWARZ_ADDITIVE) {  /* A^-1 from U (LAPACK dpotri), packed */
                int info = 0, ni = (int)n;
                dpotri_("L", &ni, a, &ni, &info);
                for (int64_t r = 0; r < n; r++)
                    memcpy(dst + packed_at(n, r), a + r * n + r, (n - r) * sizeof(double));
            } else {  /* the centre's rows of A^-1 = its columns: A x = e_(n-d+c) */
                double *u = malloc((n * (n + 1) / 2 + 1) * sizeof(double));
                for (int64_t r = 0; r < n; r++)
                    memcpy(u + packed_at(n, r), a + r * n + r, (n - r) * sizeof(double));
                for (int64_t c = 0; c < d; c++) {
                    double *row = dst + c * n;
                    memset(row, 0, n * sizeof(double));
                    row[n - d + c] = 1.0;
                    packed_cholesky_solve(u, n, row);
                }
                free(u);
            }
            continue;
        }
        status[i] = n_outer[i] == 0 ? ST_FLOATING : pinv ? ST_PINV : ST_FALLBACK;
        if (!use_pinv)  /* Cholesky destroyed a: gather it again */
            gather(s, k, d, nodes, where, a_ptr, a_idx, a_val, &dummy, 0, 0, a, y);
        if (eigh(a, (int)n, w) != 0) {  /* no decomposition: no correction from this patch */
            int64_t size = variant == SCHWARZ_ADDITIVE ? n * (n + 1) / 2 : d * n;
            memset(dst, 0, size * sizeof(double));
            discarded[i] = n;
            continue;
        }
        if (variant == SCHWARZ_ADDITIVE)
            discarded[i] = pinv_rows(a, w, n, 0, rcond, 1, dst);
        else
            discarded[i] = pinv_rows(a, w, n, n - d, rcond, 0, dst);
    }
    free(where); free(a); free(w); free(y);
}

/* Apply the stored patches to r (n_union * d, union positions). SCHWARZ_ADDITIVE with
 * keep_centre = 0: z += sum_i R_i^T A_i^-1 R_i r (z: n_union * d); with keep_centre = 1,
 * and always for SCHWARZ_RESTRICTED: out[i] = the centre's d entries of A_i^-1 R_i r
 * (out: n_patches * d). */
void apply_patches(int64_t n_patches, const int64_t *ptr, const int64_t *nodes, int64_t d,
                   int64_t variant, int64_t keep_centre, const int64_t *offsets,
                   const double *store, const int64_t *status, const double *r, double *z,
                   double *out)
{
    int64_t kmax = largest_patch(n_patches, ptr);
    double *y = malloc((kmax * d + 1) * sizeof(double));
    double *x = malloc((kmax * d + 1) * sizeof(double));
    for (int64_t i = 0; i < n_patches; i++) {
        int64_t s = ptr[i], k = ptr[i + 1] - s, n = k * d;
        const double *f = store + offsets[i];
        for (int64_t j = 0; j < k; j++)
            memcpy(y + (k - 1 - j) * d, r + nodes[s + j] * d, d * sizeof(double));
        if (variant == SCHWARZ_RESTRICTED) {
            for (int64_t c = 0; c < d; c++) {
                const double *row = f + c * n;
                double acc = 0.0;
                for (int64_t q = 0; q < n; q++) acc += row[q] * y[q];
                out[i * d + c] = acc;
            }
            continue;
        }
        const double *sol = x;
        packed_symmetric_product(f, n, y, x);
        if (keep_centre) {
            memcpy(out + i * d, sol + n - d, d * sizeof(double));
            continue;
        }
        for (int64_t j = 0; j < k; j++) {
            double *zj = z + nodes[s + j] * d;
            const double *sj = sol + (k - 1 - j) * d;
            for (int64_t c = 0; c < d; c++) zj[c] += sj[c];
        }
    }
    free(y); free(x);
}
