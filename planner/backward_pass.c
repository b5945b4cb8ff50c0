/* CILQG's backward pass for M UAVs, compiled (planner/backward_pass.py holds the NumPy
 * original, the same equations line by line; the module docstring has the shapes).
 *
 * Per UAV, from j = N-1 down to 0, with z = (b, u), AB = [A | B] (NB x NZ):
 *   q  = g + AB^T V_x                 QQ = H + AB^T V_xx AB      (NZ, NZ x NZ)
 *   Q_uu = QQ_uu + mu I, Cholesky-checked; k = -Q_uu^-1 Q_u, K = -Q_uu^-1 Q_ux, box-kept
 *   V_x  = Q_x + K^T (Q_uu k + Q_u) + Q_ux^T k
 *   V_xx = Q_xx + K^T (Q_uu K + Q_ux) + Q_ux^T K, symmetrised
 * A UAV whose Q_uu is not positive definite stops there with ok = 0 (its pass is discarded).
 */
#include <math.h>
#include <string.h>

#define NB 20
#define NU 3
#define NZ (NB + NU)

/* LAPACK's dpotrf test on the lower triangle: every pivot positive (NaN fails) */
static int positive_definite3(const double a[NU][NU]) {
    double d = a[0][0];
    if (!(d > 0.0)) return 0;
    double l00 = sqrt(d), l10 = a[1][0] / l00, l20 = a[2][0] / l00;
    d = a[1][1] - l10 * l10;
    if (!(d > 0.0)) return 0;
    double l11 = sqrt(d), l21 = (a[2][1] - l20 * l10) / l11;
    d = a[2][2] - l20 * l20 - l21 * l21;
    return d > 0.0;
}

static void inverse3(const double a[NU][NU], double out[NU][NU]) {
    double c00 = a[1][1] * a[2][2] - a[1][2] * a[2][1];
    double c01 = a[1][2] * a[2][0] - a[1][0] * a[2][2];
    double c02 = a[1][0] * a[2][1] - a[1][1] * a[2][0];
    double det = a[0][0] * c00 + a[0][1] * c01 + a[0][2] * c02;
    double s = 1.0 / det;
    out[0][0] = c00 * s;
    out[0][1] = (a[0][2] * a[2][1] - a[0][1] * a[2][2]) * s;
    out[0][2] = (a[0][1] * a[1][2] - a[0][2] * a[1][1]) * s;
    out[1][0] = c01 * s;
    out[1][1] = (a[0][0] * a[2][2] - a[0][2] * a[2][0]) * s;
    out[1][2] = (a[0][2] * a[1][0] - a[0][0] * a[1][2]) * s;
    out[2][0] = c02 * s;
    out[2][1] = (a[0][1] * a[2][0] - a[0][0] * a[2][1]) * s;
    out[2][2] = (a[0][0] * a[1][1] - a[0][1] * a[1][0]) * s;
}

/* step cut so that u + step stays in [lo, hi], never reversed (backward_pass._towards) */
static double towards(double u, double step, double lo, double hi) {
    double t = u + step;
    double cut = (t < lo ? lo : (t > hi ? hi : t)) - u;
    return cut * step < 0.0 ? 0.0 : cut;
}

/* backward_pass.keep_in_box for one UAV's stage: k [NU], gain [NU][NB] replaced in place */
static void keep_in_box(double k[NU], double gain[NU][NB], const double quu[NU][NU],
                        const double qu[NU], const double qux[NU][NB], const double un[NU],
                        const double lo[NU], const double hi[NU], const double slack[NU]) {
    double box_lo[NU], box_hi[NU], newton[NU];
    int pas[NU], any = 0;
    for (int i = 0; i < NU; i++) {
        box_lo[i] = lo[i] - slack[i];
        box_hi[i] = hi[i] + slack[i];
        double t = un[i] + k[i];
        pas[i] = (t > box_hi[i]) || (t < box_lo[i]);
        any |= pas[i];
        newton[i] = k[i];
    }
    if (!any) return;
    double k_c[NU], h[NU][NU], h_inv[NU][NU], r[NU], kept[NU];
    for (int i = 0; i < NU; i++) k_c[i] = pas[i] ? towards(un[i], newton[i], lo[i], hi[i]) : 0.0;
    for (int i = 0; i < NU; i++)
        for (int j = 0; j < NU; j++)
            h[i][j] = (!pas[i] && !pas[j]) ? quu[i][j] : (i == j && pas[i] ? 1.0 : 0.0);
    inverse3(h, h_inv);
    for (int i = 0; i < NU; i++) {
        double acc = qu[i];
        for (int j = 0; j < NU; j++) acc += quu[i][j] * k_c[j];
        r[i] = pas[i] ? 0.0 : acc;
    }
    for (int i = 0; i < NU; i++) {
        double step = k_c[i];
        for (int j = 0; j < NU; j++) step -= h_inv[i][j] * r[j];
        kept[i] = pas[i] ? k_c[i] : towards(un[i], step, box_lo[i], box_hi[i]);
    }
    double model = 0.0;
    for (int i = 0; i < NU; i++) {
        double hk = 0.0;
        for (int j = 0; j < NU; j++) hk += quu[i][j] * kept[j];
        model += kept[i] * qu[i] + 0.5 * kept[i] * hk;
    }
    if (model > 0.0) { /* the Newton step scaled into the trigger box; the gain unchanged */
        double scale = INFINITY;
        for (int i = 0; i < NU; i++) {
            double room = newton[i] > 0.0 ? (box_hi[i] - un[i]) / newton[i]
                        : (newton[i] < 0.0 ? (box_lo[i] - un[i]) / newton[i] : INFINITY);
            if (room < scale) scale = room;
        }
        scale = scale < 0.0 ? 0.0 : (scale > 1.0 ? 1.0 : scale);
        for (int i = 0; i < NU; i++) k[i] = scale * newton[i];
        return;
    }
    for (int i = 0; i < NU; i++) {
        k[i] = kept[i];
        for (int c = 0; c < NB; c++) {
            double acc = 0.0;
            for (int j = 0; j < NU; j++) acc -= h_inv[i][j] * (pas[j] ? 0.0 : qux[j][c]);
            gain[i][c] = acc;
        }
    }
}

/* the sizes compiled in, checked by the loader against planner's */
int swarmtrack_backward_pass_sizes(void) { return NB * 100 + NU; }

/* Shapes (C order): ab [M, N, NB, NZ], grads [M, N, NZ], hess [M, N, NZ, NZ], vx [M, NB] and
 * vxx [M, NB, NB] (the terminal value, overwritten), mu [M], u_nom [M, N, NU], lo, hi, slack
 * [NU]; out: k [M, N, NU], gain [M, N, NU, NB], d1 and d2 [M], ok [M]. */
void swarmtrack_backward_pass_v1(int m_count, int n, const double *ab, const double *grads,
                                 const double *hess, double *vx_all, double *vxx_all,
                                 const double *mu, const double *u_nom, const double *lo,
                                 const double *hi, const double *slack, double *k_out,
                                 double *gain_out, double *d1, double *d2, int *ok) {
    double w[NB][NZ], q[NZ], qq[NZ][NZ], quu[NU][NU], quu_inv[NU][NU], qux[NU][NB];
    double t[NU][NB], quu_k[NU], vxx_new[NB][NB];
    for (int m = 0; m < m_count; m++) {
        double *vx = vx_all + (long)m * NB;
        double (*vxx)[NB] = (double (*)[NB])(vxx_all + (long)m * NB * NB);
        d1[m] = 0.0;
        d2[m] = 0.0;
        ok[m] = 1;
        memset(k_out + (long)m * n * NU, 0, sizeof(double) * n * NU);
        memset(gain_out + (long)m * n * NU * NB, 0, sizeof(double) * n * NU * NB);
        for (int j = n - 1; j >= 0; j--) {
            long stage = (long)m * n + j;
            const double (*a)[NZ] = (const double (*)[NZ])(ab + stage * NB * NZ);
            const double *g = grads + stage * NZ;
            const double (*h)[NZ] = (const double (*)[NZ])(hess + stage * NZ * NZ);
            double *k = k_out + stage * NU;
            double (*gain)[NB] = (double (*)[NB])(gain_out + stage * NU * NB);
            for (int c = 0; c < NZ; c++) q[c] = g[c];
            for (int i = 0; i < NB; i++)
                for (int c = 0; c < NZ; c++) q[c] += a[i][c] * vx[i];
            for (int i = 0; i < NB; i++) {
                for (int c = 0; c < NZ; c++) w[i][c] = 0.0;
                for (int l = 0; l < NB; l++)
                    for (int c = 0; c < NZ; c++) w[i][c] += vxx[i][l] * a[l][c];
            }
            for (int r = 0; r < NZ; r++)
                for (int c = 0; c < NZ; c++) qq[r][c] = h[r][c];
            for (int i = 0; i < NB; i++)
                for (int r = 0; r < NZ; r++) {
                    double air = a[i][r];
                    for (int c = 0; c < NZ; c++) qq[r][c] += air * w[i][c];
                }
            for (int i = 0; i < NU; i++) {
                for (int jj = 0; jj < NU; jj++) quu[i][jj] = qq[NB + i][NB + jj];
                quu[i][i] += mu[m];
                for (int c = 0; c < NB; c++) qux[i][c] = qq[NB + i][c];
            }
            if (!positive_definite3(quu)) {
                ok[m] = 0;
                break;
            }
            inverse3(quu, quu_inv);
            const double *qu = q + NB;
            for (int i = 0; i < NU; i++) {
                double acc = 0.0;
                for (int jj = 0; jj < NU; jj++) acc -= quu_inv[i][jj] * qu[jj];
                k[i] = acc;
                for (int c = 0; c < NB; c++) {
                    double s = 0.0;
                    for (int jj = 0; jj < NU; jj++) s -= quu_inv[i][jj] * qux[jj][c];
                    gain[i][c] = s;
                }
            }
            keep_in_box(k, gain, quu, qu, qux, u_nom + stage * NU, lo, hi, slack);
            for (int i = 0; i < NU; i++) {
                double acc = 0.0;
                for (int jj = 0; jj < NU; jj++) acc += quu[i][jj] * k[jj];
                quu_k[i] = acc;
                d1[m] += k[i] * qu[i];
                d2[m] += 0.5 * k[i] * acc;
            }
            for (int c = 0; c < NB; c++) {
                double acc = q[c];
                for (int i = 0; i < NU; i++) acc += gain[i][c] * (quu_k[i] + qu[i]) + qux[i][c] * k[i];
                vx[c] = acc;
            }
            for (int i = 0; i < NU; i++)
                for (int c = 0; c < NB; c++) {
                    double acc = qux[i][c];
                    for (int jj = 0; jj < NU; jj++) acc += quu[i][jj] * gain[jj][c];
                    t[i][c] = acc;
                }
            for (int r = 0; r < NB; r++)
                for (int c = 0; c < NB; c++) {
                    double acc = qq[r][c];
                    for (int i = 0; i < NU; i++) acc += gain[i][r] * t[i][c] + qux[i][r] * gain[i][c];
                    vxx_new[r][c] = acc;
                }
            for (int r = 0; r < NB; r++)
                for (int c = 0; c < NB; c++) vxx[r][c] = 0.5 * (vxx_new[r][c] + vxx_new[c][r]);
        }
    }
}
