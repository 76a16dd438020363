/* lterror._kernel: the analysis's per-run arithmetic in fused passes (issue 13).
 *
 * numpy makes one pass over memory per operation: the luminance, the difference from the
 * reference, its square, its sum, the shifted difference, its square... each a 2 MB array at
 * 512^2, read and written again. These functions do the same arithmetic in one pass each, in
 * float64, with the GIL released (the analysis runs them on its threads). They use only the buffer
 * protocol (no numpy headers): every array is a C-contiguous float32 or float64 buffer.
 *
 * The reference implementation is the numpy code in lterror.ensemble and lterror.spectrum (used
 * when this module is not built, or with LTERROR_NO_KERNEL=1); tests/test_kernel_fused.py checks
 * that both give the same numbers.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#ifdef __linux__
#include <errno.h>
#include <sys/mman.h>
#include <unistd.h>
#endif

#define MAX_PLANES 4
#define MAX_BATCH 64
#define MAX_TARGETS 4

typedef struct {
    Py_buffer view;
    int taken;
} Buf;

static void release(Buf *b) {
    if (b->taken) {
        PyBuffer_Release(&b->view);
        b->taken = 0;
    }
}

/* A C-contiguous buffer of float32 ('f') or float64 ('d') items; size is its item count (0 = any). */
static int take(PyObject *obj, Buf *b, int writable, int allow_float32, Py_ssize_t size, const char *what) {
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &b->view, flags) < 0) {
        PyErr_Format(PyExc_TypeError, "lterror._kernel: %s must be a C-contiguous%s array", what,
                     writable ? " writable" : "");
        return -1;
    }
    b->taken = 1;
    const char *f = b->view.format ? b->view.format : "B";
    if (*f == '<' || *f == '=' || *f == '@') f++;
    int ok = (strcmp(f, "d") == 0 && b->view.itemsize == 8) ||
             (allow_float32 && strcmp(f, "f") == 0 && b->view.itemsize == 4);
    if (!ok) {
        PyErr_Format(PyExc_TypeError, "lterror._kernel: %s must be float64%s, not format '%s'", what,
                     allow_float32 ? " or float32" : "", f);
        release(b);
        return -1;
    }
    if (size && b->view.len / b->view.itemsize != size) {
        PyErr_Format(PyExc_ValueError, "lterror._kernel: %s has %zd items, expected %zd", what,
                     b->view.len / b->view.itemsize, size);
        release(b);
        return -1;
    }
    return 0;
}

static int take_optional(PyObject *obj, Buf *b, int writable, Py_ssize_t size, const char *what) {
    b->taken = 0;
    if (obj == Py_None) return 0;
    return take(obj, b, writable, 0, size, what);
}

#define DATA(b) ((double *)(b).view.buf)

/* Vector code for the machine it runs on: the hot passes are compiled twice, for AVX2 and for
 * the x86-64 baseline, and the loader picks one (the same IEEE operations either way: no fused
 * multiply-adds, -ffp-contract=off; only the order of the partial sums differs). */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
#define HOT __attribute__((target_clones("avx2", "default")))
#else
#define HOT
#endif

typedef struct {
    Py_ssize_t C, H, W, top, left, h, wd;
    int frame_sum, set_shift, is32[MAX_PLANES];
    const void *planes[MAX_PLANES];
    double w[MAX_PLANES];
    const double *R, *I;
    double *S, *X, *SO, *row;
} LumArgs;

/* One row of the common case of lum_pass: Y of three float32 planes, its sum (returned), and with
 * a reference x = (Y - Y_ref) (times inverse) into xr with sum x^2 into *a, else x = Y. The flags
 * are constants at each call, so each use is one loop without branches. */
static inline __attribute__((always_inline)) double lum_row3(
    Py_ssize_t n, const float *restrict p0, const float *restrict p1, const float *restrict p2, const double *w,
    const double *restrict rr, const double *restrict ir, double *restrict xr, double *a_out, const int with_ref,
    const int relative) {
    const double w0 = w[0], w1 = w[1], w2 = w[2];
    double t = 0.0, a = 0.0;
#pragma omp simd reduction(+ : t, a)
    for (Py_ssize_t k = 0; k < n; k++) {
        double y = w0 * (double)p0[k];
        y += w1 * (double)p1[k];
        y += w2 * (double)p2[k];
        t += y;
        if (with_ref) {
            const double v = relative ? (y - rr[k]) * ir[k] : y - rr[k];
            xr[k] = v;
            a += v * v;
        } else {
            xr[k] = y;
        }
    }
    *a_out = a;
    return t;
}

/* The pass of luminance_errors (see there); out: frame total, sum x^2, q. */
HOT static void lum_pass(const LumArgs *A, double *out) {
    double *row = A->row;
    const double *R = A->R, *I = A->I;
    double *S = A->S, *X = A->X, *SO = A->SO;
    const Py_ssize_t C = A->C, H = A->H, W = A->W, top = A->top, left = A->left, h = A->h, wd = A->wd;
    const int frame_sum = A->frame_sum, set_shift = A->set_shift;
    const Py_ssize_t r_begin = frame_sum ? 0 : top, r_end = frame_sum ? H : top + h;
    const Py_ssize_t c_begin = frame_sum ? 0 : left, c_end = frame_sum ? W : left + wd;
    double total = 0.0, sx2 = 0.0, q = 0.0;
    /* the common row, three float32 planes with no shifted difference to form and the region's
     * columns the summed ones: one loop (lum_row3) makes Y, its sum and x, with a reference also
     * sum x^2 (the same operations in the same order as the general path below) */
    const int fused = C == 3 && A->is32[0] && A->is32[1] && A->is32[2] && !S && c_begin == left &&
                      c_end == left + wd;
    for (Py_ssize_t r = r_begin; r < r_end; r++) {
        if (fused && r >= top && r < top + h) {
            const Py_ssize_t o = (r - top) * wd;
            const float *p0 = (const float *)A->planes[0] + r * W + left,
                        *p1 = (const float *)A->planes[1] + r * W + left,
                        *p2 = (const float *)A->planes[2] + r * W + left;
            double t, a = 0.0;
            if (!R)  /* no reference: x = Y (pass 1's cache slot) */
                t = lum_row3(wd, p0, p1, p2, A->w, NULL, NULL, X + o, &a, 0, 0);
            else if (I)
                t = lum_row3(wd, p0, p1, p2, A->w, R + o, I + o, X + o, &a, 1, 1);
            else
                t = lum_row3(wd, p0, p1, p2, A->w, R + o, NULL, X + o, &a, 1, 0);
            total += t;
            sx2 += a;
            continue;
        }
        /* the luminance of this row, plane by plane (each loop vectorises) */
        for (Py_ssize_t c = 0; c < C; c++) {
            const double wc = A->w[c];
            if (A->is32[c]) {
                const float *p = (const float *)A->planes[c] + r * W;
                if (c == 0)
                    for (Py_ssize_t j = c_begin; j < c_end; j++) row[j] = wc * (double)p[j];
                else
                    for (Py_ssize_t j = c_begin; j < c_end; j++) row[j] += wc * (double)p[j];
            } else {
                const double *p = (const double *)A->planes[c] + r * W;
                if (c == 0)
                    for (Py_ssize_t j = c_begin; j < c_end; j++) row[j] = wc * p[j];
                else
                    for (Py_ssize_t j = c_begin; j < c_end; j++) row[j] += wc * p[j];
            }
        }
        double t = 0.0;
#pragma omp simd reduction(+ : t)
        for (Py_ssize_t j = c_begin; j < c_end; j++) t += row[j];
        total += t;
        if (r < top || r >= top + h) continue;
        const Py_ssize_t o = (r - top) * wd;
        const double *restrict y = row + left;
        double *restrict xr = X + o;
        if (!R) {
            memcpy(xr, y, sizeof(double) * (size_t)wd);
            continue;
        }
        /* short loops over one row (in L1), each vectorised: d, then s from d, then x from d */
        const double *restrict rr = R + o, *restrict ir = I ? I + o : NULL;
        for (Py_ssize_t k = 0; k < wd; k++) xr[k] = y[k] - rr[k];
        if (S) {  /* the shifted difference s = (d - D) w: its square sum, and s itself with s_out */
            double *restrict shr = S + o, *restrict sr = SO ? SO + o : NULL;
            if (set_shift) memcpy(shr, xr, sizeof(double) * (size_t)wd);
            double b = 0.0;
            if (ir && sr) {
#pragma omp simd reduction(+ : b)
                for (Py_ssize_t k = 0; k < wd; k++) {
                    const double v = (xr[k] - shr[k]) * ir[k];
                    sr[k] = v;
                    b += v * v;
                }
            } else if (ir) {
#pragma omp simd reduction(+ : b)
                for (Py_ssize_t k = 0; k < wd; k++) {
                    const double v = (xr[k] - shr[k]) * ir[k];
                    b += v * v;
                }
            } else if (sr) {
#pragma omp simd reduction(+ : b)
                for (Py_ssize_t k = 0; k < wd; k++) {
                    const double v = xr[k] - shr[k];
                    sr[k] = v;
                    b += v * v;
                }
            } else {
#pragma omp simd reduction(+ : b)
                for (Py_ssize_t k = 0; k < wd; k++) {
                    const double v = xr[k] - shr[k];
                    b += v * v;
                }
            }
            q += b;
        }
        double a = 0.0;
        if (ir) {
#pragma omp simd reduction(+ : a)
            for (Py_ssize_t k = 0; k < wd; k++) {
                const double v = xr[k] * ir[k];
                xr[k] = v;
                a += v * v;
            }
        } else {
#pragma omp simd reduction(+ : a)
            for (Py_ssize_t k = 0; k < wd; k++) a += xr[k] * xr[k];
        }
        sx2 += a;
    }
    out[0] = total;
    out[1] = sx2;
    out[2] = q;
}

/* luminance_errors(planes, weights, height, width, top, left, reference, inverse, shift,
 *                  set_shift, x_out, s_out, frame_sum) -> (frame_total, sum_x2, q)
 *
 * planes: 1 to 4 float32 or float64 (height x width) buffers; weights: as many floats. Per pixel
 * Y = sum_c weights[c] planes[c]. In the region (x_out's h x w pixels at top, left):
 *   reference None: x_out = Y.
 *   else:           d = Y - reference, x = d (times inverse), x_out = x, sum_x2 = sum x^2;
 *                   with shift: (set_shift: shift = d), s = (d - shift) (times inverse),
 *                   q = sum s^2, and s_out = s if given.
 * frame_total is sum Y over the whole frame with frame_sum true (else over the region). */
static PyObject *luminance_errors(PyObject *self, PyObject *args) {
    PyObject *planes_obj, *weights_obj, *ref_obj, *inv_obj, *shift_obj, *x_obj, *s_obj;
    Py_ssize_t H, W, top, left;
    int set_shift, frame_sum;
    if (!PyArg_ParseTuple(args, "OOnnnnOOOpOOp", &planes_obj, &weights_obj, &H, &W, &top, &left, &ref_obj,
                          &inv_obj, &shift_obj, &set_shift, &x_obj, &s_obj, &frame_sum))
        return NULL;
    PyObject *planes = PySequence_Fast(planes_obj, "planes must be a sequence");
    if (!planes) return NULL;
    PyObject *weights = PySequence_Fast(weights_obj, "weights must be a sequence");
    if (!weights) {
        Py_DECREF(planes);
        return NULL;
    }
    Py_ssize_t C = PySequence_Fast_GET_SIZE(planes);
    Buf pl[MAX_PLANES], ref = {0}, inv = {0}, sh = {0}, xo = {0}, so = {0};
    memset(pl, 0, sizeof(pl));
    double w[MAX_PLANES];
    int is32[MAX_PLANES];
    PyObject *result = NULL;
    Py_ssize_t h = 0, wd = 0;
    if (C < 1 || C > MAX_PLANES || PySequence_Fast_GET_SIZE(weights) != C) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel: 1 to 4 planes and one weight per plane");
        goto done;
    }
    for (Py_ssize_t c = 0; c < C; c++) {
        if (take(PySequence_Fast_GET_ITEM(planes, c), &pl[c], 0, 1, H * W, "a plane") < 0) goto done;
        is32[c] = pl[c].view.itemsize == 4;
        w[c] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(weights, c));
        if (PyErr_Occurred()) goto done;
    }
    if (take(x_obj, &xo, 1, 0, 0, "x_out") < 0) goto done;
    if (xo.view.ndim != 2) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel: x_out must be 2-d (the region)");
        goto done;
    }
    h = xo.view.shape[0];
    wd = xo.view.shape[1];
    if (top < 0 || left < 0 || top + h > H || left + wd > W) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel: the region does not fit in the frame");
        goto done;
    }
    if (take_optional(ref_obj, &ref, 0, h * wd, "reference") < 0 ||
        take_optional(inv_obj, &inv, 0, h * wd, "inverse") < 0 ||
        take_optional(shift_obj, &sh, 1, h * wd, "shift") < 0 ||
        take_optional(s_obj, &so, 1, h * wd, "s_out") < 0)
        goto done;
    if (so.taken && !sh.taken) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel: s_out needs shift");
        goto done;
    }

    double sums[3] = {0.0, 0.0, 0.0};
    LumArgs args_ = {C, H, W, top, left, h, wd, frame_sum, set_shift, {0}, {0}, {0}, ref.taken ? DATA(ref) : NULL,
                     inv.taken ? DATA(inv) : NULL, sh.taken ? DATA(sh) : NULL, DATA(xo), so.taken ? DATA(so) : NULL,
                     NULL};
    for (Py_ssize_t c = 0; c < C; c++) {
        args_.is32[c] = is32[c];
        args_.planes[c] = pl[c].view.buf;
        args_.w[c] = w[c];
    }
    int failed = 0;
    Py_BEGIN_ALLOW_THREADS
    args_.row = (double *)malloc(sizeof(double) * (size_t)W);
    if (!args_.row) {
        failed = 1;
    } else {
        lum_pass(&args_, sums);
        free(args_.row);
    }
    Py_END_ALLOW_THREADS
    if (failed) {
        PyErr_NoMemory();
        goto done;
    }
    result = Py_BuildValue("ddd", sums[0], sums[1], sums[2]);
done:
    for (int c = 0; c < MAX_PLANES; c++) release(&pl[c]);
    release(&ref);
    release(&inv);
    release(&sh);
    release(&xo);
    release(&so);
    Py_DECREF(planes);
    Py_DECREF(weights);
    return result;
}

/* The pass of add_planes (see there): total (C x n) += the K runs' planes. */
HOT static void mean_pass(double *total, Py_ssize_t C, Py_ssize_t K, Py_ssize_t n, Buf (*pl)[MAX_PLANES]) {
    const Py_ssize_t tile = 2048;
    for (Py_ssize_t c = 0; c < C; c++) {
        double *t = total + c * n;
        for (Py_ssize_t p0 = 0; p0 < n; p0 += tile) {
            Py_ssize_t p1 = p0 + tile < n ? p0 + tile : n;
            for (Py_ssize_t k = 0; k < K; k++) {
                if (pl[k][c].view.itemsize == 4) {
                    const float *x = (const float *)pl[k][c].view.buf;
                    for (Py_ssize_t p = p0; p < p1; p++) t[p] += (double)x[p];
                } else {
                    const double *x = (const double *)pl[k][c].view.buf;
                    for (Py_ssize_t p = p0; p < p1; p++) t[p] += x[p];
                }
            }
        }
    }
}

/* add_planes(total, runs): total (C x n float64) += each run's C planes (float32 or float64, n
 * items each), run after run in the given order: the same sums as adding the runs one by one,
 * with the total read and written once per call instead of once per run. */
static PyObject *add_planes(PyObject *self, PyObject *args) {
    PyObject *total_obj, *runs_obj;
    if (!PyArg_ParseTuple(args, "OO", &total_obj, &runs_obj)) return NULL;
    PyObject *runs = PySequence_Fast(runs_obj, "runs must be a sequence");
    if (!runs) return NULL;
    Py_ssize_t K = PySequence_Fast_GET_SIZE(runs), C = 0;
    Buf tot = {0}, pl[MAX_BATCH][MAX_PLANES];
    memset(pl, 0, sizeof(pl));
    PyObject *result = NULL;
    if (K > MAX_BATCH) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel.add_planes: at most 64 runs per call");
        goto done;
    }
    if (take(total_obj, &tot, 1, 0, 0, "total") < 0) goto done;
    for (Py_ssize_t k = 0; k < K; k++) {
        PyObject *run = PySequence_Fast(PySequence_Fast_GET_ITEM(runs, k), "a run must be a sequence of planes");
        if (!run) goto done;
        Py_ssize_t c_k = PySequence_Fast_GET_SIZE(run);
        if (k == 0) C = c_k;
        if (c_k != C || C < 1 || C > MAX_PLANES) {
            Py_DECREF(run);
            PyErr_SetString(PyExc_ValueError, "lterror._kernel.add_planes: every run needs the same 1 to 4 planes");
            goto done;
        }
        for (Py_ssize_t c = 0; c < C; c++) {
            if (take(PySequence_Fast_GET_ITEM(run, c), &pl[k][c], 0, 1, 0, "a plane") < 0) {
                Py_DECREF(run);
                goto done;
            }
        }
        Py_DECREF(run);
    }
    Py_ssize_t n = C ? tot.view.len / 8 / C : 0;
    for (Py_ssize_t k = 0; k < K; k++)
        for (Py_ssize_t c = 0; c < C; c++)
            if (pl[k][c].view.len / pl[k][c].view.itemsize != n) {
                PyErr_SetString(PyExc_ValueError, "lterror._kernel.add_planes: a plane's size differs from the total's");
                goto done;
            }
    Py_BEGIN_ALLOW_THREADS
    mean_pass(DATA(tot), C, K, n, pl);
    Py_END_ALLOW_THREADS
    Py_INCREF(Py_None);
    result = Py_None;
done:
    release(&tot);
    for (Py_ssize_t k = 0; k < MAX_BATCH; k++)
        for (int c = 0; c < MAX_PLANES; c++) release(&pl[k][c]);
    Py_DECREF(runs);
    return result;
}

/* radial_power(spectra, scales, colptr, rows, data, out, sum_power) -> None
 *
 * spectra: K half spectra as rfft2 gives them, each as float64 pairs (re, im), m entries, with
 * powers p_kj = re^2 + im^2. out (K x bins) row k = scales[k] * A p_k for the radial-average
 * operator A by columns (CSC: colptr int32 m + 1, rows int32 < bins, data float64); with sum_power
 * (m float64): sum_power += sum_k scales[k] p_k. One pass over the K spectra together, so the
 * operator and sum_power are read once per batch; each run's bins come in two copies used in
 * turn (neighbouring entries share a bin: one copy would make each add wait for the one before). */
#define LANES 2
HOT static void radial_pass(Py_ssize_t K, Py_ssize_t m, Py_ssize_t bins, const double *const *F, const double *scale,
                            const int *CP, const int *RW, const double *D, double *lanes, double *SP) {
    double p[MAX_BATCH];
    for (Py_ssize_t j = 0; j < m; j++) {
        double sp = 0.0;
        for (Py_ssize_t k = 0; k < K; k++) {
            const double re = F[k][2 * j], im = F[k][2 * j + 1];
            p[k] = re * re + im * im;
            sp += scale[k] * p[k];
        }
        if (SP) SP[j] += sp;
        /* a bin's K sums side by side: one vector add per entry (for the batch's K = 4 in full) */
        double *lane = lanes + (j & (LANES - 1)) * bins * K;
        if (K == 4) {
            for (int e = CP[j]; e < CP[j + 1]; e++) {
                const double d = D[e];
                double *to = lane + (Py_ssize_t)RW[e] * 4;
                for (int k = 0; k < 4; k++) to[k] += d * p[k];
            }
        } else {
            for (int e = CP[j]; e < CP[j + 1]; e++) {
                const double d = D[e];
                double *to = lane + (Py_ssize_t)RW[e] * K;
                for (Py_ssize_t k = 0; k < K; k++) to[k] += d * p[k];
            }
        }
    }
}

static PyObject *radial_power(PyObject *self, PyObject *args) {
    PyObject *f_obj, *sc_obj, *cp_obj, *rw_obj, *dt_obj, *out_obj, *sp_obj;
    if (!PyArg_ParseTuple(args, "OOOOOOO", &f_obj, &sc_obj, &cp_obj, &rw_obj, &dt_obj, &out_obj, &sp_obj))
        return NULL;
    Buf f[MAX_BATCH], dt = {0}, out = {0}, sp = {0};
    memset(f, 0, sizeof(f));
    Py_buffer cp = {0}, rw = {0};
    int have_cp = 0, have_rw = 0;
    double *lanes = NULL, scale[MAX_BATCH];
    const double *F[MAX_BATCH];
    PyObject *result = NULL, *fs = NULL, *scs = NULL;
    Py_ssize_t K = 0, m = 0;
    if (!(fs = PySequence_Fast(f_obj, "spectra must be a sequence")) ||
        !(scs = PySequence_Fast(sc_obj, "scales must be a sequence")))
        goto done;
    K = PySequence_Fast_GET_SIZE(fs);
    if (K < 1 || K > MAX_BATCH || PySequence_Fast_GET_SIZE(scs) != K) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel.radial_power: 1 to 64 spectra and one scale each");
        goto done;
    }
    for (Py_ssize_t k = 0; k < K; k++) {
        if (take(PySequence_Fast_GET_ITEM(fs, k), &f[k], 0, 0, k ? 2 * m : 0, "a spectrum") < 0) goto done;
        if (k == 0) m = f[0].view.len / 16;
        F[k] = DATA(f[k]);
        scale[k] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(scs, k));
        if (PyErr_Occurred()) goto done;
    }
    if (take(out_obj, &out, 1, 0, 0, "out") < 0) goto done;
    Py_ssize_t bins = out.view.len / 8 / K;
    if (bins * K * 8 != out.view.len) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel.radial_power: out must hold K x bins values");
        goto done;
    }
    if (PyObject_GetBuffer(cp_obj, &cp, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) goto done;
    have_cp = 1;
    if (PyObject_GetBuffer(rw_obj, &rw, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) goto done;
    have_rw = 1;
    if (cp.itemsize != 4 || rw.itemsize != 4 || cp.len / 4 != m + 1) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel.radial_power: colptr (m + 1) and rows must be int32");
        goto done;
    }
    Py_ssize_t nnz = rw.len / 4;
    if (take(dt_obj, &dt, 0, 0, nnz, "data") < 0 || take_optional(sp_obj, &sp, 1, m, "sum_power") < 0) goto done;
    const int *CP = (const int *)cp.buf, *RW = (const int *)rw.buf;
    if (CP[0] != 0 || CP[m] != nnz) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel.radial_power: colptr does not match rows");
        goto done;
    }
    for (Py_ssize_t j = 0; j < m; j++)  /* checked once: the loop below trusts them */
        if (CP[j + 1] < CP[j]) {
            PyErr_SetString(PyExc_ValueError, "lterror._kernel.radial_power: colptr is not increasing");
            goto done;
        }
    for (Py_ssize_t e = 0; e < nnz; e++)
        if (RW[e] < 0 || RW[e] >= bins) {
            PyErr_SetString(PyExc_ValueError, "lterror._kernel.radial_power: a bin index is out of range");
            goto done;
        }
    lanes = (double *)calloc((size_t)LANES * (size_t)K * (size_t)bins, sizeof(double));
    if (!lanes) {
        PyErr_NoMemory();
        goto done;
    }
    Py_BEGIN_ALLOW_THREADS
    radial_pass(K, m, bins, F, scale, CP, RW, DATA(dt), lanes, sp.taken ? DATA(sp) : NULL);
    double *O = DATA(out);
    for (Py_ssize_t k = 0; k < K; k++)
        for (Py_ssize_t b = 0; b < bins; b++) {
            double t = 0.0;
            for (int l = 0; l < LANES; l++) t += lanes[(l * bins + b) * K + k];
            O[k * bins + b] = scale[k] * t;
        }
    Py_END_ALLOW_THREADS
    Py_INCREF(Py_None);
    result = Py_None;
done:
    free(lanes);
    for (Py_ssize_t k = 0; k < MAX_BATCH; k++) release(&f[k]);
    release(&dt);
    release(&out);
    release(&sp);
    if (have_cp) PyBuffer_Release(&cp);
    if (have_rw) PyBuffer_Release(&rw);
    Py_XDECREF(fs);
    Py_XDECREF(scs);
    return result;
}

typedef struct {
    Py_ssize_t K, n, n_cells;
    int need_s, from_shift, cell_of[MAX_BATCH], n_targets[MAX_BATCH];
    double a[MAX_BATCH], b[MAX_BATCH];
    Buf *X, *S, *e2, *e2mu, *e4, *dd, *shb;
    Buf (*T)[MAX_TARGETS];
    double *q; /* K: sum_pixels s_k^2 out, or NULL */
} AccArgs;

/* One run of a tile in acc_pass: its squares into the tile's sums and, with need_s, its shifted
 * difference s (given, or x - D) into sum_dd, q and its cell's sums; one loop over the tile, so
 * that x and s are read once. The flags are constants at each call: the compiler makes a loop per
 * combination, without branches inside. */
static inline __attribute__((always_inline)) double acc_run(
    Py_ssize_t len, const double *x, const double *s_in, const double *D, double ak, double bk, double *s2,
    double *s2m, double *s4, double *sdd, double *cell, const int need_s, const int from_d, const int with_dd,
    const int with_cell) {
    double t = 0.0;
#pragma omp simd reduction(+ : t)
    for (Py_ssize_t i = 0; i < len; i++) {
        const double x2 = x[i] * x[i];
        const double e = ak * x2;
        s2[i] += e;
        s2m[i] += bk * x2;
        s4[i] += e * e;
        if (need_s) {
            const double si = from_d ? x[i] - D[i] : s_in[i];
            const double si2 = si * si;
            if (with_dd) sdd[i] += si2;
            t += si2;
            if (with_cell) cell[i] += si;
        }
    }
    return t;
}

/* The pass of accumulate_errors (see there). */
HOT static void acc_pass(const AccArgs *A) {
    const Py_ssize_t K = A->K, n = A->n, n_cells = A->n_cells;
    const int need_s = A->need_s, from_shift = A->from_shift;
    const int *cell_of = A->cell_of, *n_targets = A->n_targets;
    const double *a = A->a, *b = A->b;
    Buf *X = A->X, *S = A->S, e2 = *A->e2, e2mu = *A->e2mu, e4 = *A->e4, dd = *A->dd, shb = *A->shb;
    Buf (*T)[MAX_TARGETS] = A->T;
    const double *xp[MAX_BATCH], *sp[MAX_BATCH];
    for (Py_ssize_t k = 0; k < K; k++) {
        xp[k] = DATA(X[k]);
        sp[k] = need_s && !from_shift ? DATA(S[k]) : NULL;
    }
    const double *D = from_shift ? DATA(shb) : NULL;
    double qk[MAX_BATCH] = {0};
    double *E2 = DATA(e2), *E2M = DATA(e2mu), *E4 = DATA(e4), *DD = dd.taken ? DATA(dd) : NULL;
    /* tiles of pixels: the batch's partial sums of a tile stay in L1 between the runs */
    enum { TILE = 256 };
    double s2[TILE], s2m[TILE], s4[TILE], sdd[TILE], cs[MAX_BATCH][TILE];
    for (Py_ssize_t p0 = 0; p0 < n; p0 += TILE) {
        const Py_ssize_t len = p0 + TILE < n ? TILE : n - p0;
        for (Py_ssize_t i = 0; i < len; i++) s2[i] = s2m[i] = s4[i] = sdd[i] = 0.0;
        for (Py_ssize_t c = 0; c < n_cells; c++)
            if (n_targets[c])
                for (Py_ssize_t i = 0; i < len; i++) cs[c][i] = 0.0;
        for (Py_ssize_t k = 0; k < K; k++) {
            const double *x = xp[k] + p0, *s = sp[k] ? sp[k] + p0 : NULL, *d = D ? D + p0 : NULL;
            const int c = cell_of[k];
            double *cell = c >= 0 && n_targets[c] ? cs[c] : NULL;
            const double ak = a[k], bk = b[k];
            double t = 0.0;
            /* (x - D or s given) x (sum_dd or not) x (a cell or not) */
            const int code = !need_s ? 8 : (d ? 4 : 0) | (DD ? 2 : 0) | (cell ? 1 : 0);
            switch (code) {
            case 8: acc_run(len, x, s, d, ak, bk, s2, s2m, s4, sdd, cell, 0, 0, 0, 0); break;
            case 7: t = acc_run(len, x, s, d, ak, bk, s2, s2m, s4, sdd, cell, 1, 1, 1, 1); break;
            case 6: t = acc_run(len, x, s, d, ak, bk, s2, s2m, s4, sdd, cell, 1, 1, 1, 0); break;
            case 5: t = acc_run(len, x, s, d, ak, bk, s2, s2m, s4, sdd, cell, 1, 1, 0, 1); break;
            case 4: t = acc_run(len, x, s, d, ak, bk, s2, s2m, s4, sdd, cell, 1, 1, 0, 0); break;
            case 3: t = acc_run(len, x, s, d, ak, bk, s2, s2m, s4, sdd, cell, 1, 0, 1, 1); break;
            case 2: t = acc_run(len, x, s, d, ak, bk, s2, s2m, s4, sdd, cell, 1, 0, 1, 0); break;
            case 1: t = acc_run(len, x, s, d, ak, bk, s2, s2m, s4, sdd, cell, 1, 0, 0, 1); break;
            default: t = acc_run(len, x, s, d, ak, bk, s2, s2m, s4, sdd, cell, 1, 0, 0, 0); break;
            }
            qk[k] += t;
        }
        for (Py_ssize_t i = 0; i < len; i++) {
            E2[p0 + i] += s2[i];
            E2M[p0 + i] += s2m[i];
            E4[p0 + i] += s4[i];
        }
        if (DD)
            for (Py_ssize_t i = 0; i < len; i++) DD[p0 + i] += sdd[i];
        for (Py_ssize_t c = 0; c < n_cells; c++)
            for (int t = 0; t < n_targets[c]; t++) {
                double *tp = DATA(T[c][t]) + p0;
                for (Py_ssize_t i = 0; i < len; i++) tp[i] += cs[c][i];
            }
    }
    if (A->q)
        for (Py_ssize_t k = 0; k < K; k++) A->q[k] = qk[k];
}

/* accumulate_errors(xs, ss, shift, spp, coef, sum_e2, sum_e2_mu, sum_e4, sum_dd, cells, targets[, want_q])
 *   -> None, or with want_q (ss None, shift given) the K values q_k = sum_pixels s_k^2
 *
 * A batch of K runs' error planes x_k and shifted differences s_k (n float64 each). ss None and
 * shift given: s_k = x_k - shift (absolute errors, where x is d itself: the same numbers, without a
 * stack of s to write and read back); both None: no target and no sum_dd may need s. Per pixel, with e2 = spp_k x_k^2:
 *   sum_e2 += sum_k e2,  sum_e2_mu += sum_k coef_k x_k^2,  sum_e4 += sum_k e2^2,
 *   sum_dd += sum_k s_k^2 (if given),
 *   for each cell c (a list of run numbers) and each target array of targets[c]:
 *       target += sum_{k in c} s_k.
 * The batch's sums are formed first and added once, as the numpy path's matrix products do. */
static PyObject *accumulate_errors(PyObject *self, PyObject *args) {
    PyObject *xs_obj, *ss_obj, *shift_obj, *spp_obj, *coef_obj, *e2_obj, *e2mu_obj, *e4_obj, *dd_obj, *cells_obj,
        *tg_obj;
    int want_q = 0;
    if (!PyArg_ParseTuple(args, "OOOOOOOOOOO|p", &xs_obj, &ss_obj, &shift_obj, &spp_obj, &coef_obj, &e2_obj,
                          &e2mu_obj, &e4_obj, &dd_obj, &cells_obj, &tg_obj, &want_q))
        return NULL;
    PyObject *xs = NULL, *ss = NULL, *spp = NULL, *coef = NULL, *cells = NULL, *tgs = NULL, *result = NULL;
    Buf X[MAX_BATCH], S[MAX_BATCH], e2 = {0}, e2mu = {0}, e4 = {0}, dd = {0}, shb = {0};
    Buf T[MAX_BATCH][MAX_TARGETS];
    memset(X, 0, sizeof(X));
    memset(S, 0, sizeof(S));
    memset(T, 0, sizeof(T));
    double a[MAX_BATCH], b[MAX_BATCH];
    int cell_of[MAX_BATCH], n_targets[MAX_BATCH];
    Py_ssize_t K = 0, n = 0, n_cells = 0;
    if (!(xs = PySequence_Fast(xs_obj, "xs must be a sequence"))) goto done;
    K = PySequence_Fast_GET_SIZE(xs);
    if (K < 1 || K > MAX_BATCH) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel.accumulate_errors: 1 to 64 runs per batch");
        goto done;
    }
    if (take(e2_obj, &e2, 1, 0, 0, "sum_e2") < 0) goto done;
    n = e2.view.len / 8;
    if (take(e2mu_obj, &e2mu, 1, 0, n, "sum_e2_mu") < 0 || take(e4_obj, &e4, 1, 0, n, "sum_e4") < 0 ||
        take_optional(dd_obj, &dd, 1, n, "sum_dd") < 0 || take_optional(shift_obj, &shb, 0, n, "shift") < 0)
        goto done;
    if (!(spp = PySequence_Fast(spp_obj, "spp must be a sequence")) ||
        !(coef = PySequence_Fast(coef_obj, "coef must be a sequence")))
        goto done;
    if (PySequence_Fast_GET_SIZE(spp) != K || PySequence_Fast_GET_SIZE(coef) != K) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel.accumulate_errors: one spp and coef per run");
        goto done;
    }
    int need_s = dd.taken;
    for (Py_ssize_t k = 0; k < K; k++) {
        if (take(PySequence_Fast_GET_ITEM(xs, k), &X[k], 0, 0, n, "an x plane") < 0) goto done;
        a[k] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(spp, k));
        b[k] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(coef, k));
        if (PyErr_Occurred()) goto done;
        cell_of[k] = -1;
    }
    if (!(cells = PySequence_Fast(cells_obj, "cells must be a sequence")) ||
        !(tgs = PySequence_Fast(tg_obj, "targets must be a sequence")))
        goto done;
    n_cells = PySequence_Fast_GET_SIZE(cells);
    if (n_cells > MAX_BATCH || PySequence_Fast_GET_SIZE(tgs) != n_cells) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel.accumulate_errors: one target list per cell");
        goto done;
    }
    for (Py_ssize_t c = 0; c < n_cells; c++) {
        PyObject *members = PySequence_Fast(PySequence_Fast_GET_ITEM(cells, c), "a cell must be a sequence");
        if (!members) goto done;
        for (Py_ssize_t i = 0; i < PySequence_Fast_GET_SIZE(members); i++) {
            Py_ssize_t k = PyLong_AsSsize_t(PySequence_Fast_GET_ITEM(members, i));
            if (k < 0 || k >= K || cell_of[k] != -1) {
                Py_DECREF(members);
                if (!PyErr_Occurred())
                    PyErr_SetString(PyExc_ValueError, "lterror._kernel.accumulate_errors: each run in at most one cell");
                goto done;
            }
            cell_of[k] = (int)c;
        }
        Py_DECREF(members);
        PyObject *targets = PySequence_Fast(PySequence_Fast_GET_ITEM(tgs, c), "a cell's targets must be a sequence");
        if (!targets) goto done;
        n_targets[c] = (int)PySequence_Fast_GET_SIZE(targets);
        if (n_targets[c] > MAX_TARGETS) {
            Py_DECREF(targets);
            PyErr_SetString(PyExc_ValueError, "lterror._kernel.accumulate_errors: at most 4 targets per cell");
            goto done;
        }
        for (int t = 0; t < n_targets[c]; t++) {
            if (take(PySequence_Fast_GET_ITEM(targets, t), &T[c][t], 1, 0, n, "a target") < 0) {
                Py_DECREF(targets);
                goto done;
            }
        }
        Py_DECREF(targets);
        if (n_targets[c]) need_s = 1;
    }
    int from_shift = 0;
    if (want_q) {
        if (ss_obj != Py_None || !shb.taken) {
            PyErr_SetString(PyExc_ValueError, "lterror._kernel.accumulate_errors: want_q needs shift and ss = None");
            goto done;
        }
        need_s = 1;
    }
    if (need_s && ss_obj == Py_None) {
        if (!shb.taken) {
            PyErr_SetString(PyExc_ValueError, "lterror._kernel.accumulate_errors: ss or shift is needed for targets or sum_dd");
            goto done;
        }
        from_shift = 1;
    } else if (need_s) {
        if (!(ss = PySequence_Fast(ss_obj, "ss must be a sequence"))) goto done;
        if (PySequence_Fast_GET_SIZE(ss) != K) {
            PyErr_SetString(PyExc_ValueError, "lterror._kernel.accumulate_errors: one s plane per run");
            goto done;
        }
        for (Py_ssize_t k = 0; k < K; k++)
            if (take(PySequence_Fast_GET_ITEM(ss, k), &S[k], 0, 0, n, "an s plane") < 0) goto done;
    }

    double q_out[MAX_BATCH];
    AccArgs args_ = {K, n, n_cells, need_s, from_shift, {0}, {0}, {0}, {0}, X, S, &e2, &e2mu, &e4, &dd, &shb, T,
                     want_q ? q_out : NULL};
    for (Py_ssize_t k = 0; k < K; k++) {
        args_.cell_of[k] = cell_of[k];
        args_.a[k] = a[k];
        args_.b[k] = b[k];
    }
    for (Py_ssize_t c = 0; c < n_cells; c++) args_.n_targets[c] = n_targets[c];
    Py_BEGIN_ALLOW_THREADS
    acc_pass(&args_);
    Py_END_ALLOW_THREADS
    if (want_q) {
        result = PyTuple_New(K);
        if (!result) goto done;
        for (Py_ssize_t k = 0; k < K; k++) {
            PyObject *v = PyFloat_FromDouble(q_out[k]);
            if (!v) {
                Py_CLEAR(result);
                goto done;
            }
            PyTuple_SET_ITEM(result, k, v);
        }
    } else {
        Py_INCREF(Py_None);
        result = Py_None;
    }
done:
    for (Py_ssize_t k = 0; k < MAX_BATCH; k++) {
        release(&X[k]);
        release(&S[k]);
        for (int t = 0; t < MAX_TARGETS; t++) release(&T[k][t]);
    }
    release(&e2);
    release(&e2mu);
    release(&e4);
    release(&dd);
    release(&shb);
    Py_XDECREF(xs);
    Py_XDECREF(ss);
    Py_XDECREF(spp);
    Py_XDECREF(coef);
    Py_XDECREF(cells);
    Py_XDECREF(tgs);
    return result;
}

/* touch_pages(buffer, step) -> None: write a zero byte at every step-th byte of the writable
 * buffer, without the GIL. Fresh memory's page faults are taken here rather than in the pass that
 * writes the memory next; numpy's strided assignment keeps the GIL below 500 elements (a 256 x 256
 * slot has 128 pages), so the other thread's Python waited on every fault (issue 13: 4000 runs
 * at 256 x 256 reference-less). */
static PyObject *touch_pages(PyObject *self, PyObject *args) {
    PyObject *obj;
    Py_ssize_t step;
    if (!PyArg_ParseTuple(args, "On", &obj, &step)) return NULL;
    if (step < 1) {
        PyErr_SetString(PyExc_ValueError, "lterror._kernel.touch_pages: step must be at least 1 byte");
        return NULL;
    }
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_WRITABLE | PyBUF_SIMPLE) < 0) return NULL;
    volatile char *p = (volatile char *)view.buf;
    const Py_ssize_t len = view.len;
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t i = 0; i < len; i += step) p[i] = 0;
    Py_END_ALLOW_THREADS
    PyBuffer_Release(&view);
    Py_RETURN_NONE;
}

#ifdef __linux__
/* The whole pages inside a buffer: [*begin, *end), empty where it holds none. */
static void whole_pages(const Py_buffer *view, uintptr_t *begin, uintptr_t *end) {
    const uintptr_t page = (uintptr_t)sysconf(_SC_PAGESIZE);
    *begin = ((uintptr_t)view->buf + page - 1) / page * page;
    *end = ((uintptr_t)view->buf + (uintptr_t)view->len) / page * page;
}
#endif

/* release_pages(buffer) -> bool: give the whole pages inside the writable buffer back to the
 * system (madvise MADV_DONTNEED: they read as zeros afterwards), without the GIL; False where
 * this is not Linux. For anonymous memory whose contents are not needed any more: the
 * reference-less cache releases its chunks as pass 2 finishes with them, on the pass's threads,
 * instead of unmapping 2 GB on one thread at the end. */
static PyObject *release_pages(PyObject *self, PyObject *args) {
    PyObject *obj;
    if (!PyArg_ParseTuple(args, "O", &obj)) return NULL;
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_WRITABLE | PyBUF_SIMPLE) < 0) return NULL;
#ifdef __linux__
    uintptr_t begin, end;
    whole_pages(&view, &begin, &end);
    int rc = 0, err = 0;
    if (end > begin) {
        Py_BEGIN_ALLOW_THREADS
        rc = madvise((void *)begin, end - begin, MADV_DONTNEED);
        err = errno;
        Py_END_ALLOW_THREADS
    }
    PyBuffer_Release(&view);
    if (rc != 0) {
        errno = err;
        return PyErr_SetFromErrno(PyExc_OSError);
    }
    Py_RETURN_TRUE;
#else
    PyBuffer_Release(&view);
    Py_RETURN_FALSE;
#endif
}

/* populate_pages(buffer) -> bool: make the whole pages inside the writable buffer resident and
 * writable now, without the GIL (madvise MADV_POPULATE_WRITE, Linux 5.14 on: the page faults
 * taken in one call instead of one trap per page; the contents are not changed). False where the
 * system cannot (then touch_pages does it page by page). */
static PyObject *populate_pages(PyObject *self, PyObject *args) {
    PyObject *obj;
    if (!PyArg_ParseTuple(args, "O", &obj)) return NULL;
    Py_buffer view;
    if (PyObject_GetBuffer(obj, &view, PyBUF_WRITABLE | PyBUF_SIMPLE) < 0) return NULL;
    int ok = 0;
#if defined(__linux__) && defined(MADV_POPULATE_WRITE)
    uintptr_t begin, end;
    whole_pages(&view, &begin, &end);
    volatile char *p = (volatile char *)view.buf;
    const Py_ssize_t len = view.len;
    Py_BEGIN_ALLOW_THREADS
    ok = end <= begin || madvise((void *)begin, end - begin, MADV_POPULATE_WRITE) == 0;
    if (ok) { /* the partial pages at either end, by writing into them (their bytes kept) */
        if (len > 0) p[0] = p[0];
        if (len > 0) p[len - 1] = p[len - 1];
    }
    Py_END_ALLOW_THREADS
#endif
    PyBuffer_Release(&view);
    return PyBool_FromLong(ok);
}

static PyMethodDef methods[] = {
    {"luminance_errors", luminance_errors, METH_VARARGS,
     "luminance_errors(planes, weights, height, width, top, left, reference, inverse, shift, set_shift, x_out, "
     "s_out, frame_sum) -> (frame_total, sum_x2, q): a run's luminance, error and shifted difference in one pass"},
    {"add_planes", add_planes, METH_VARARGS, "add_planes(total, runs): total += each run's planes"},
    {"radial_power", radial_power, METH_VARARGS,
     "radial_power(spectra, scales, colptr, rows, data, out, sum_power): the radial averages of |F_k|^2"},
    {"accumulate_errors", accumulate_errors, METH_VARARGS,
     "accumulate_errors(xs, ss, shift, spp, coef, sum_e2, sum_e2_mu, sum_e4, sum_dd, cells, targets[, want_q]): a batch's sums"},
    {"touch_pages", touch_pages, METH_VARARGS,
     "touch_pages(buffer, step): write a zero byte at every step-th byte, without the GIL (first use of fresh memory)"},
    {"populate_pages", populate_pages, METH_VARARGS,
     "populate_pages(buffer) -> bool: make the buffer's pages resident and writable now (their contents kept), without the GIL"},
    {"release_pages", release_pages, METH_VARARGS,
     "release_pages(buffer) -> bool: give the whole pages inside the buffer back to the system (they read as zeros), without the GIL"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_kernel",
                                    "lterror's fused per-run passes (see lterror.ensemble)", -1, methods,
                                    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&module); }
