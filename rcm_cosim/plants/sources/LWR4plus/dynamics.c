/* Rigid-body kinematics and dynamics of the KUKA LWR4+ (standard DH, 7 revolute joints).
 *
 * Conventions. Link i (1..7) carries DH frame i; T_{i-1,i} = Rz(theta) Tz(d) Tx(a) Rx(alpha) with
 * theta = q_i + theta_offset_i, so R_i = Rz(theta) Rx(alpha). Joint i turns link i about z_{i-1}.
 * Every per-link quantity below is expressed in link i's own frame, referred to origin i. In that
 * frame two things are constant (independent of q), which keeps the recursions cheap:
 *   z_i = R_i^T e_z = (0, sin alpha, cos alpha)          joint i axis,
 *   r_i = R_i^T (a cos theta, a sin theta, d) = (a, d sin alpha, d cos alpha)
 *                                                        origin i-1 -> origin i.
 * The joint's motion subspace at origin i is S_i = (z_i, z_i x r_i) (angular; linear).
 * Spatial vectors are (angular; linear). The geometry comes from the generated lwr4plus_params.h, the
 * links' inertial parameters from an LwrLinks set (the nominal table's for the functions without one).
 * No global mutable state: every function works on its arguments and its own stack.
 */
#include "dynamics.h"

#include <math.h>
#include <stddef.h>

#include "lwr4plus_params.h"

typedef struct {
    double x, y, z;
} vec3;

/* Symmetric 3x3 matrix. */
typedef struct {
    double xx, yy, zz, xy, xz, yz;
} sym3;

/* Per-call joint geometry: trig of theta and alpha, joint axis z, offset r and S's linear part v = z x r,
 * all in link i's frame (see the header comment). */
typedef struct {
    double ct, st, ca, sa;
    vec3 z, r, v;
} joint_geom;

static const double zeros[LWR_NJ] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};

static vec3 v3(double x, double y, double z)
{
    vec3 o;
    o.x = x;
    o.y = y;
    o.z = z;
    return o;
}

static vec3 add(vec3 a, vec3 b) { return v3(a.x + b.x, a.y + b.y, a.z + b.z); }
static vec3 scale(vec3 a, double s) { return v3(s * a.x, s * a.y, s * a.z); }
static double dot(vec3 a, vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }

static vec3 cross(vec3 a, vec3 b)
{
    return v3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

/* R_i^T x: a frame i-1 vector in frame i coordinates (Rz(theta)^T, then Rx(alpha)^T). */
static vec3 rot_t(const joint_geom *g, vec3 x)
{
    const double w0 = g->ct * x.x + g->st * x.y;
    const double w1 = -g->st * x.x + g->ct * x.y;
    return v3(w0, g->ca * w1 + g->sa * x.z, -g->sa * w1 + g->ca * x.z);
}

/* R_i x: a frame i vector in frame i-1 coordinates (Rx(alpha), then Rz(theta)). */
static vec3 rot(const joint_geom *g, vec3 x)
{
    const double w1 = g->ca * x.y - g->sa * x.z;
    const double w2 = g->sa * x.y + g->ca * x.z;
    return v3(g->ct * x.x - g->st * w1, g->st * x.x + g->ct * w1, w2);
}

static vec3 sym_mul(const sym3 *J, vec3 x)
{
    return v3(J->xx * x.x + J->xy * x.y + J->xz * x.z,
              J->xy * x.x + J->yy * x.y + J->yz * x.z,
              J->xz * x.x + J->yz * x.y + J->zz * x.z);
}

/* R_i J R_i^T: rotate about x by alpha, then about z by theta (each a plane rotation). */
static sym3 sym_rot(const joint_geom *g, const sym3 *J)
{
    const double c = g->ca, s = g->sa, cc = c * c, ss = s * s, cs = c * s;
    const double C = g->ct, S = g->st, CC = C * C, SS = S * S, CS = C * S;
    const double xx = J->xx;
    const double yy = cc * J->yy - 2.0 * cs * J->yz + ss * J->zz;
    const double xy = c * J->xy - s * J->xz;
    const double xz = s * J->xy + c * J->xz;
    const double yz = cs * (J->yy - J->zz) + (cc - ss) * J->yz;
    sym3 o;
    o.xx = CC * xx - 2.0 * CS * xy + SS * yy;
    o.yy = SS * xx + 2.0 * CS * xy + CC * yy;
    o.zz = ss * J->yy + 2.0 * cs * J->yz + cc * J->zz;
    o.xy = CS * (xx - yy) + (CC - SS) * xy;
    o.xz = C * xz - S * yz;
    o.yz = S * xz + C * yz;
    return o;
}

/* Joint geometry at q; ca, sa: cos and sin of the DH alphas (NULL: computed here). */
static void geometry_trig(const double q[LWR_NJ], const double *ca, const double *sa, joint_geom g[LWR_NJ])
{
    int i;
    for (i = 0; i < LWR_NJ; ++i) {
        const double th = q[i] + LWR_DH_THETA[i];
        joint_geom *p = &g[i];
        p->ct = cos(th);
        p->st = sin(th);
        p->ca = ca != NULL ? ca[i] : cos(LWR_DH_ALPHA[i]);
        p->sa = sa != NULL ? sa[i] : sin(LWR_DH_ALPHA[i]);
        p->z = v3(0.0, p->sa, p->ca);
        p->r = v3(LWR_DH_A[i], LWR_DH_D[i] * p->sa, LWR_DH_D[i] * p->ca);
        p->v = cross(p->z, p->r);
    }
}

static void geometry(const double q[LWR_NJ], joint_geom g[LWR_NJ]) { geometry_trig(q, NULL, NULL, g); }

/* Geometry with the alphas' trig precomputed in the link set (the same values). */
static void geometry_links(const LwrLinks *L, const double q[LWR_NJ], joint_geom g[LWR_NJ])
{
    geometry_trig(q, L->cos_alpha, L->sin_alpha, g);
}

void lwr_links_make(const double *mass, const double *com, const double *inertia, LwrLinks *out)
{
    int i;
    for (i = 0; i < LWR_NJ; ++i) {
        out->cos_alpha[i] = cos(LWR_DH_ALPHA[i]);
        out->sin_alpha[i] = sin(LWR_DH_ALPHA[i]);
        /* parallel axis: J = I_c + m (|c|^2 E - c c^T), h = m c */
        const double mi = mass[i];
        const double *c = &com[3 * i];
        const double *I = &inertia[6 * i]; /* xx, yy, zz, xy, xz, yz */
        const double cc = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
        LwrLink *k = &out->link[i];
        k->m = mi;
        k->h[0] = mi * c[0];
        k->h[1] = mi * c[1];
        k->h[2] = mi * c[2];
        k->J[0] = I[0] + mi * (cc - c[0] * c[0]);
        k->J[1] = I[1] + mi * (cc - c[1] * c[1]);
        k->J[2] = I[2] + mi * (cc - c[2] * c[2]);
        k->J[3] = I[3] - mi * c[0] * c[1];
        k->J[4] = I[4] - mi * c[0] * c[2];
        k->J[5] = I[5] - mi * c[1] * c[2];
    }
}

void lwr_links_nominal(LwrLinks *out) { lwr_links_make(LWR_MASS, &LWR_COM[0][0], &LWR_INERTIA[0][0], out); }

/* Link i of set L: mass m, first moment h and inertia J about origin i, in frame i. */
static void link_inertia(const LwrLinks *L, int i, double *m, vec3 *h, sym3 *J)
{
    const LwrLink *k = &L->link[i];
    *m = k->m;
    *h = v3(k->h[0], k->h[1], k->h[2]);
    J->xx = k->J[0];
    J->yy = k->J[1];
    J->zz = k->J[2];
    J->xy = k->J[3];
    J->xz = k->J[4];
    J->yz = k->J[5];
}

/* Recursive Newton-Euler on precomputed geometry: tau = M qdd + C qd - (generalised force of gravity)
 * - J_tip^T f_tip - J_wall^T f_wall, the last two when ext is not NULL: the forces act on link 7 at
 * points on its z axis, so they enter as an external wrench on link 7 (no Jacobian needed). */
static void rnea_geom(const LwrLinks *L, const joint_geom g[LWR_NJ], const double qd[LWR_NJ],
                      const double qdd[LWR_NJ], const double gravity[3], const LwrToolForces *ext,
                      double tau[LWR_NJ])
{
    vec3 f[LWR_NJ], n[LWR_NJ];
    /* Base acceleration -g stands in for gravity on every link. */
    vec3 w = v3(0.0, 0.0, 0.0), dw = w, a = v3(-gravity[0], -gravity[1], -gravity[2]);
    vec3 fa = v3(0.0, 0.0, 0.0), fb = fa; /* the external forces, carried into frame 7 */
    int i;

    if (ext != NULL) {
        fa = v3(ext->f_tip[0], ext->f_tip[1], ext->f_tip[2]);
        fb = v3(ext->f_wall[0], ext->f_wall[1], ext->f_wall[2]);
    }

    for (i = 0; i < LWR_NJ; ++i) {
        const joint_geom *p = &g[i];
        double m;
        vec3 h, wr;
        sym3 J;
        link_inertia(L, i, &m, &h, &J);
        wr = rot_t(p, w);
        w = add(wr, scale(p->z, qd[i]));
        /* dw = R^T dw_{i-1} + z qdd + (R^T w_{i-1}) x z qd */
        dw = add(rot_t(p, dw), add(scale(p->z, qdd[i]), scale(cross(wr, p->z), qd[i])));
        /* origin i is fixed on link i, and origin i-1 is on joint i's axis:
         * a = R^T a_{i-1} + dw x r + w x (w x r) */
        a = add(rot_t(p, a), add(cross(dw, p->r), cross(w, cross(w, p->r))));
        /* net force and moment about origin i: f = m a + dw x h + w x (w x h), n = J dw + w x J w + h x a */
        f[i] = add(scale(a, m), add(cross(dw, h), cross(w, cross(w, h))));
        n[i] = add(add(sym_mul(&J, dw), cross(w, sym_mul(&J, w))), cross(h, a));
        if (ext != NULL) {
            fa = rot_t(p, fa);
            fb = rot_t(p, fb);
        }
    }
    if (ext != NULL) {
        /* link 7 needs that much less from its joint: f -= fa + fb, n -= (d_a e_z) x fa + (d_b e_z) x fb */
        const double da = ext->tip_offset, db = ext->wall_offset;
        f[LWR_NJ - 1] = add(f[LWR_NJ - 1], scale(add(fa, fb), -1.0));
        n[LWR_NJ - 1] = add(n[LWR_NJ - 1], v3(da * fa.y + db * fb.y, -da * fa.x - db * fb.x, 0.0));
    }

    /* Backward: wrench (n about origin i, f) that link i-1 exerts on the subtree from link i. */
    for (i = LWR_NJ - 1; i >= 0; --i) {
        const joint_geom *p = &g[i];
        tau[i] = dot(p->z, n[i]) + dot(p->v, f[i]);
        if (i > 0) {
            /* to frame i-1 about origin i-1: f' = R f, n' = R (n + r x f) */
            n[i - 1] = add(n[i - 1], rot(p, add(n[i], cross(p->r, f[i]))));
            f[i - 1] = add(f[i - 1], rot(p, f[i]));
        }
    }
}

/* The Newton-Euler recursion at rest (qd = qdd = 0, no external force): the gravity torques g(q), the
 * same numbers as rnea_geom with zero rates (the terms dropped here are exact zeros there). */
static void gravity_geom(const LwrLinks *L, const joint_geom g[LWR_NJ], const double gravity[3], double tau[LWR_NJ])
{
    vec3 f[LWR_NJ], n[LWR_NJ];
    vec3 a = v3(-gravity[0], -gravity[1], -gravity[2]);
    int i;
    for (i = 0; i < LWR_NJ; ++i) {
        const LwrLink *k = &L->link[i];
        a = rot_t(&g[i], a);
        f[i] = scale(a, k->m);
        n[i] = cross(v3(k->h[0], k->h[1], k->h[2]), a);
    }
    for (i = LWR_NJ - 1; i >= 0; --i) {
        const joint_geom *p = &g[i];
        tau[i] = dot(p->z, n[i]) + dot(p->v, f[i]);
        if (i > 0) {
            n[i - 1] = add(n[i - 1], rot(p, add(n[i], cross(p->r, f[i]))));
            f[i - 1] = add(f[i - 1], rot(p, f[i]));
        }
    }
}

/* Composite-rigid-body mass matrix on precomputed geometry (M fully filled, symmetric). */
static void crba_geom(const LwrLinks *L, const joint_geom g[LWR_NJ], double M[LWR_NJ * LWR_NJ])
{
    /* Composite inertia of the subtree from link i, in frame i about origin i. */
    double cm[LWR_NJ];
    vec3 ch[LWR_NJ];
    sym3 cJ[LWR_NJ];
    int i, j;

    for (i = 0; i < LWR_NJ; ++i)
        link_inertia(L, i, &cm[i], &ch[i], &cJ[i]);

    for (i = LWR_NJ - 1; i >= 0; --i) {
        const joint_geom *p = &g[i];
        const double m = cm[i];
        const vec3 h = ch[i];
        /* spatial force of a unit rate of joint i: n = J z + h x v, f = m v + z x h */
        vec3 n = add(sym_mul(&cJ[i], p->z), cross(h, p->v));
        vec3 f = add(scale(p->v, m), cross(p->z, h));
        M[i * LWR_NJ + i] = dot(p->z, n) + dot(p->v, f);

        for (j = i; j > 0; --j) {
            const joint_geom *pj = &g[j];
            const joint_geom *pp = &g[j - 1];
            double val;
            /* to frame j-1 about origin j-1: f' = R f, n' = R (n + r x f) */
            n = rot(pj, add(n, cross(pj->r, f)));
            f = rot(pj, f);
            val = dot(pp->z, n) + dot(pp->v, f);
            M[i * LWR_NJ + (j - 1)] = val;
            M[(j - 1) * LWR_NJ + i] = val;
        }

        if (i > 0) {
            /* Add this composite to the parent's: rotate by R_i and move the origin by s = R_i r_i:
             * h' = hr + m s, J' = R J R^T + 2 (s.hr) E - s hr^T - hr s^T + m (|s|^2 E - s s^T), hr = R h. */
            const vec3 s = rot(p, p->r);
            const vec3 hr = rot(p, h);
            const sym3 Jr = sym_rot(p, &cJ[i]);
            const double sh = dot(s, hr), ss = dot(s, s);
            sym3 *P = &cJ[i - 1];
            cm[i - 1] += m;
            ch[i - 1] = add(ch[i - 1], add(hr, scale(s, m)));
            P->xx += Jr.xx + 2.0 * (sh - s.x * hr.x) + m * (ss - s.x * s.x);
            P->yy += Jr.yy + 2.0 * (sh - s.y * hr.y) + m * (ss - s.y * s.y);
            P->zz += Jr.zz + 2.0 * (sh - s.z * hr.z) + m * (ss - s.z * s.z);
            P->xy += Jr.xy - s.x * hr.y - hr.x * s.y - m * s.x * s.y;
            P->xz += Jr.xz - s.x * hr.z - hr.x * s.z - m * s.x * s.z;
            P->yz += Jr.yz - s.y * hr.z - hr.y * s.z - m * s.y * s.z;
        }
    }
}

/* A frame in the base frame: origin o and rotation matrix columns x, y, z. */
typedef struct {
    vec3 o, x, y, z;
} frame;

/* A x for a frame's rotation A = [x y z]. */
static vec3 frame_mul(const frame *A, double a, double b, double c)
{
    return add(add(scale(A->x, a), scale(A->y, b)), scale(A->z, c));
}

/* DH frames 0..7 in the base frame: F_i = F_{i-1} Rz(theta) Tz(d) Tx(a) Rx(alpha). */
static void frames(const joint_geom g[LWR_NJ], frame F[LWR_NJ + 1])
{
    int i;
    F[0].o = v3(0.0, 0.0, 0.0);
    F[0].x = v3(1.0, 0.0, 0.0);
    F[0].y = v3(0.0, 1.0, 0.0);
    F[0].z = v3(0.0, 0.0, 1.0);
    for (i = 0; i < LWR_NJ; ++i) {
        const joint_geom *p = &g[i];
        const frame *A = &F[i];
        frame *B = &F[i + 1];
        const double a = LWR_DH_A[i];
        /* columns of Rz(theta) Rx(alpha): (ct, st, 0), (-st ca, ct ca, sa), (st sa, -ct sa, ca) */
        B->x = frame_mul(A, p->ct, p->st, 0.0);
        B->y = frame_mul(A, -p->st * p->ca, p->ct * p->ca, p->sa);
        B->z = frame_mul(A, p->st * p->sa, -p->ct * p->sa, p->ca);
        B->o = add(A->o, frame_mul(A, a * p->ct, a * p->st, LWR_DH_D[i]));
    }
}

static void flange_frame(const double q[LWR_NJ], frame *out)
{
    joint_geom g[LWR_NJ];
    frame F[LWR_NJ + 1];
    geometry(q, g);
    frames(g, F);
    *out = F[LWR_NJ];
}

void lwr_flange_pose(const double q[LWR_NJ], double T[16])
{
    frame f;
    flange_frame(q, &f);
    const vec3 col[4] = {f.x, f.y, f.z, f.o};
    int c;
    for (c = 0; c < 4; ++c) {
        T[c] = col[c].x;
        T[4 + c] = col[c].y;
        T[8 + c] = col[c].z;
        T[12 + c] = (c == 3) ? 1.0 : 0.0;
    }
}

void lwr_tool(const double q[LWR_NJ], double tool_length, double p_tip[3], double u_tool[3],
              double p_flange[3])
{
    frame f;
    vec3 tip;
    flange_frame(q, &f);
    tip = add(f.o, scale(f.z, tool_length));
    p_tip[0] = tip.x;
    p_tip[1] = tip.y;
    p_tip[2] = tip.z;
    u_tool[0] = -f.z.x;
    u_tool[1] = -f.z.y;
    u_tool[2] = -f.z.z;
    p_flange[0] = f.o.x;
    p_flange[1] = f.o.y;
    p_flange[2] = f.o.z;
}

/* Linear-velocity Jacobian of point p (base frame) on link 7: column i = z_{i-1} x (p - o_{i-1}). */
static void point_jacobian(const frame F[LWR_NJ + 1], vec3 p, double J[3 * LWR_NJ])
{
    int i;
    for (i = 0; i < LWR_NJ; ++i) {
        const vec3 c = cross(F[i].z, add(p, scale(F[i].o, -1.0)));
        J[i] = c.x;
        J[LWR_NJ + i] = c.y;
        J[2 * LWR_NJ + i] = c.z;
    }
}

void lwr_tip_jacobian(const double q[LWR_NJ], double tool_length, double J[3 * LWR_NJ])
{
    joint_geom g[LWR_NJ];
    frame F[LWR_NJ + 1];
    geometry(q, g);
    frames(g, F);
    point_jacobian(F, add(F[LWR_NJ].o, scale(F[LWR_NJ].z, tool_length)), J);
}

void lwr_tool_jacobians(const double q[LWR_NJ], double tool_length, double J_tip[3 * LWR_NJ],
                        double J_flange[3 * LWR_NJ])
{
    joint_geom g[LWR_NJ];
    frame F[LWR_NJ + 1];
    geometry(q, g);
    frames(g, F);
    point_jacobian(F, add(F[LWR_NJ].o, scale(F[LWR_NJ].z, tool_length)), J_tip);
    point_jacobian(F, F[LWR_NJ].o, J_flange);
}

void lwr_rnea_links(const LwrLinks *L, const double q[LWR_NJ], const double qd[LWR_NJ],
                    const double qdd[LWR_NJ], const double gravity[3], double tau[LWR_NJ])
{
    joint_geom g[LWR_NJ];
    geometry_links(L, q, g);
    rnea_geom(L, g, qd, qdd, gravity, NULL, tau);
}

void lwr_mass_matrix_links(const LwrLinks *L, const double q[LWR_NJ], double M[LWR_NJ * LWR_NJ])
{
    joint_geom g[LWR_NJ];
    geometry_links(L, q, g);
    crba_geom(L, g, M);
}

void lwr_gravity_links(const LwrLinks *L, const double q[LWR_NJ], const double gravity[3], double g_out[LWR_NJ])
{
    joint_geom g[LWR_NJ];
    geometry_links(L, q, g);
    gravity_geom(L, g, gravity, g_out);
}

int lwr_forward_dynamics_links(const LwrLinks *L, const double q[LWR_NJ], const double qd[LWR_NJ],
                               const double tau[LWR_NJ], const double gravity[3], double qdd[LWR_NJ])
{
    return lwr_forward_dynamics_tool(L, q, qd, tau, gravity, NULL, qdd);
}

int lwr_forward_dynamics_tool(const LwrLinks *L, const double q[LWR_NJ], const double qd[LWR_NJ],
                              const double tau[LWR_NJ], const double gravity[3], const LwrToolForces *ext,
                              double qdd[LWR_NJ])
{
    joint_geom g[LWR_NJ];
    double M[LWR_NJ * LWR_NJ], b[LWR_NJ], y[LWR_NJ];
    int i, j, k;

    geometry_links(L, q, g);
    crba_geom(L, g, M);
    rnea_geom(L, g, qd, zeros, gravity, ext, b);

    /* In-place Cholesky M = C C^T (lower triangle). The negated test also rejects NaN. */
    for (j = 0; j < LWR_NJ; ++j) {
        double s = M[j * LWR_NJ + j];
        for (k = 0; k < j; ++k)
            s -= M[j * LWR_NJ + k] * M[j * LWR_NJ + k];
        if (!(s > 0.0))
            return 1;
        s = sqrt(s);
        M[j * LWR_NJ + j] = s;
        for (i = j + 1; i < LWR_NJ; ++i) {
            double t = M[i * LWR_NJ + j];
            for (k = 0; k < j; ++k)
                t -= M[i * LWR_NJ + k] * M[j * LWR_NJ + k];
            M[i * LWR_NJ + j] = t / s;
        }
    }
    /* L y = tau - b, then L^T qdd = y */
    for (i = 0; i < LWR_NJ; ++i) {
        double t = tau[i] - b[i];
        for (k = 0; k < i; ++k)
            t -= M[i * LWR_NJ + k] * y[k];
        y[i] = t / M[i * LWR_NJ + i];
    }
    for (i = LWR_NJ - 1; i >= 0; --i) {
        double t = y[i];
        for (k = i + 1; k < LWR_NJ; ++k)
            t -= M[k * LWR_NJ + i] * qdd[k];
        qdd[i] = t / M[i * LWR_NJ + i];
    }
    return 0;
}

/* ---- the nominal table's links */

void lwr_rnea(const double q[LWR_NJ], const double qd[LWR_NJ], const double qdd[LWR_NJ],
              const double gravity[3], double tau[LWR_NJ])
{
    LwrLinks L;
    lwr_links_nominal(&L);
    lwr_rnea_links(&L, q, qd, qdd, gravity, tau);
}

void lwr_mass_matrix(const double q[LWR_NJ], double M[LWR_NJ * LWR_NJ])
{
    LwrLinks L;
    lwr_links_nominal(&L);
    lwr_mass_matrix_links(&L, q, M);
}

void lwr_gravity(const double q[LWR_NJ], const double gravity[3], double g[LWR_NJ])
{
    LwrLinks L;
    lwr_links_nominal(&L);
    lwr_gravity_links(&L, q, gravity, g);
}

void lwr_coriolis(const double q[LWR_NJ], const double qd[LWR_NJ], double c[LWR_NJ])
{
    LwrLinks L;
    lwr_links_nominal(&L);
    lwr_rnea_links(&L, q, qd, zeros, zeros, c);
}

int lwr_forward_dynamics(const double q[LWR_NJ], const double qd[LWR_NJ], const double tau[LWR_NJ],
                         const double gravity[3], double qdd[LWR_NJ])
{
    LwrLinks L;
    lwr_links_nominal(&L);
    return lwr_forward_dynamics_links(&L, q, qd, tau, gravity, qdd);
}
