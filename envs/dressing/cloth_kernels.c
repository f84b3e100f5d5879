/* One XPBD substep of B garments on the CPU (envs/dressing/cloth.py has the method, and the
 * torch reference this is tested against).
 *
 * Layout: every field is (V, 3, B) float32 (vertices, components, then the B envs contiguous,
 * so that every inner loop runs over the envs and vectorises); per-constraint fields are
 * (E, B). `table` lists the m constraints in sweep order (cloth.py builds it).
 */
#include <math.h>

#define CHUNK 64

/* One constraint a -> q over the B envs: x_a moves by -w_a s d, x_q by +w_q s d, with
 * s = delta lambda / length and d = x_q - x_a. inv_denom is 1 / (w_a + w_q + alpha / h^2). */
static inline void project(int B, float *a0, float *a1, float *a2, float *q0, float *q1,
                           float *q2, const float *wa, const float *wq, const float *inv_denom,
                           const float *re) {
    /* a != q and components B apart: none of these ranges overlap. (`restrict` here made
     * gcc 12 give up vectorising: "no vectype for stmt"; the selects below vectorise only
     * with -fno-trapping-math, native.py.) */
#pragma GCC ivdep
    for (int b = 0; b < B; ++b) {
        const float d0 = q0[b] - a0[b], d1 = q1[b] - a1[b], d2 = q2[b] - a2[b];
        const float l2 = d0 * d0 + d1 * d1 + d2 * d2; /* fmaxf would not vectorise */
        const float inv_len = 1.0f / sqrtf(l2 > 1e-18f ? l2 : 1e-18f);
        const float s = (re[b] * inv_len - 1.0f) * inv_denom[b];
        a0[b] -= wa[b] * s * d0;
        a1[b] -= wa[b] * s * d1;
        a2[b] -= wa[b] * s * d2;
        q0[b] += wq[b] * s * d0;
        q1[b] += wq[b] * s * d1;
        q2[b] += wq[b] * s * d2;
    }
}

/* Adds the force g on the gripper in env b, and its moment about the gripper's origin (r the
 * lever from it), to react (6, B). */
static inline void add_reaction(int B, int b, float g0, float g1, float g2, float r0, float r1,
                                float r2, float *react) {
    react[b] += g0;
    react[B + b] += g1;
    react[2 * B + b] += g2;
    react[3 * B + b] += r1 * g2 - r2 * g1;
    react[4 * B + b] += r2 * g0 - r0 * g2;
    react[5 * B + b] += r0 * g1 - r1 * g0;
}

/* The same for a constraint with one pinned end p (sign -1: a, +1: q), which also adds
 * lambda * grad C at p, and its moment about origin, to react (6, B). */
static void project_pinned(int B, float *a0, float *q0, const float *wa, const float *wq,
                           const float *inv_denom, const float *re, const float *p, float sign,
                           const float *origin, float *react) {
#pragma GCC ivdep
    for (int b = 0; b < B; ++b) {
        const float d0 = q0[b] - a0[b], d1 = q0[B + b] - a0[B + b],
                    d2 = q0[2 * B + b] - a0[2 * B + b];
        const float l2 = d0 * d0 + d1 * d1 + d2 * d2; /* fmaxf would not vectorise */
        const float inv_len = 1.0f / sqrtf(l2 > 1e-18f ? l2 : 1e-18f);
        const float s = (re[b] * inv_len - 1.0f) * inv_denom[b];
        a0[b] -= wa[b] * s * d0;
        a0[B + b] -= wa[b] * s * d1;
        a0[2 * B + b] -= wa[b] * s * d2;
        q0[b] += wq[b] * s * d0;
        q0[B + b] += wq[b] * s * d1;
        q0[2 * B + b] += wq[b] * s * d2;
        const float g0 = sign * s * d0, g1 = sign * s * d1, g2 = sign * s * d2;
        add_reaction(B, b, g0, g1, g2, p[b] - origin[b], p[B + b] - origin[B + b],
                     p[2 * B + b] - origin[2 * B + b], react);
    }
}

/* The grasp's pads: each of the S free vertices at grid positions pads[i] is held at its
 * target (grasp0 -> grasp1 at fraction s) by a zero-length spring of compliance alpha, whose
 * 1 / (w + alpha / h^2) is pad_inv_denom (S, B; 0 for a pad of no stiffness). The spring's
 * pull on the gripper, lambda * grad C, and its moment about origin go into react (6, B). */
static void project_pads(int B, int S, const int *pads, const float *pad_inv_denom,
                         const float *w, const float *grasp0, const float *grasp1, float s,
                         const float *origin, float *x, float *react) {
    for (int i = 0; i < S; ++i) {
        const long o = (long)pads[i] * 3 * B;
        float *x0 = x + o;
        const float *t0 = grasp0 + o, *t1 = grasp1 + o, *wp = w + (long)pads[i] * B;
        const float *k = pad_inv_denom + (long)i * B;
#pragma GCC ivdep
        for (int b = 0; b < B; ++b) {
            const float p0 = t0[b] + s * (t1[b] - t0[b]);
            const float p1 = t0[B + b] + s * (t1[B + b] - t0[B + b]);
            const float p2 = t0[2 * B + b] + s * (t1[2 * B + b] - t0[2 * B + b]);
            const float g0 = k[b] * (x0[b] - p0), g1 = k[b] * (x0[B + b] - p1),
                        g2 = k[b] * (x0[2 * B + b] - p2);
            x0[b] -= wp[b] * g0;
            x0[B + b] -= wp[b] * g1;
            x0[2 * B + b] -= wp[b] * g2;
            add_reaction(B, b, g0, g1, g2, p0 - origin[b], p1 - origin[B + b],
                         p2 - origin[2 * B + b], react);
        }
    }
}

/* For nb envs from b0 of vertex row x0 (x1, x2 the next components): the signed distance to
 * the nearest of C capsules (7, C, B) in best, and the vector from its axis in dbest. */
static inline void nearest_capsule(int B, int C, int b0, int nb, const float *capsules,
                                   const float *x0, const float *x1, const float *x2,
                                   float *best, float (*dbest)[CHUNK]) {
    for (int b = 0; b < nb; ++b) best[b] = INFINITY;
    for (int c = 0; c < C; ++c) {
        const float *ca0 = capsules + (0 * C + c) * (long)B + b0;
        const float *ca1 = capsules + (1 * C + c) * (long)B + b0;
        const float *ca2 = capsules + (2 * C + c) * (long)B + b0;
        const float *cb0 = capsules + (3 * C + c) * (long)B + b0;
        const float *cb1 = capsules + (4 * C + c) * (long)B + b0;
        const float *cb2 = capsules + (5 * C + c) * (long)B + b0;
        const float *rad = capsules + (6 * C + c) * (long)B + b0;
        for (int b = 0; b < nb; ++b) {
            const float ab0 = cb0[b] - ca0[b], ab1 = cb1[b] - ca1[b], ab2 = cb2[b] - ca2[b];
            const float ax0 = x0[b] - ca0[b], ax1 = x1[b] - ca1[b], ax2 = x2[b] - ca2[b];
            float den = ab0 * ab0 + ab1 * ab1 + ab2 * ab2;
            den = den > 1e-12f ? den : 1e-12f;
            float t = (ax0 * ab0 + ax1 * ab1 + ax2 * ab2) / den;
            t = t < 0.0f ? 0.0f : (t > 1.0f ? 1.0f : t);
            const float d0 = ax0 - t * ab0, d1 = ax1 - t * ab1, d2 = ax2 - t * ab2;
            const float sdf = sqrtf(d0 * d0 + d1 * d1 + d2 * d2) - rad[b];
            const int closer = sdf < best[b];
            best[b] = closer ? sdf : best[b];
            dbest[0][b] = closer ? d0 : dbest[0][b];
            dbest[1][b] = closer ? d1 : dbest[1][b];
            dbest[2][b] = closer ? d2 : dbest[2][b];
        }
    }
}

/* One substep ending at fraction s of the step. x, v (V, 3, B) in/out; x_prev scratch;
 * grasp0, grasp1 (V, 3, B): the pinned vertices' positions at the step's start and end (0
 * elsewhere, and the pads' targets), origin0, origin1 (3, B) the gripper's; free (V): 1 free,
 * 0 pinned; pads (S), pad_inv_denom (S, B): the grasp's pads (project_pads); w (V, B)
 * inverse masses (0 on pinned); inv_denom, rest (E, B); decay, friction (B); capsules (7, C, B)
 * ends a, b, radius; contact (V, 3, B) += -(collision's dx); react (6, B) += lambda * grad C
 * on the pinned vertices and its moment about the gripper's origin. */
static void substep(int V, int B, int m, const int *table,
                    const float *inv_denom, const float *rest, const float *w, const float *free,
                    int S, const int *pads, const float *pad_inv_denom,
                    const float *grasp0, const float *grasp1, const float *origin0,
                    const float *origin1, float s, float h, float gravity_h,
                    const float *decay, const float *friction, float thickness, int C,
                    const float *capsules, const unsigned char *near, float *x, float *v,
                    float *x_prev, float *origin, float *contact, float *react) {
    const long VB = (long)V * 3 * B;
    for (long i = 0; i < VB; ++i) x_prev[i] = x[i];
    for (int i = 0; i < 3 * B; ++i) origin[i] = origin0[i] + s * (origin1[i] - origin0[i]);
    for (int p = 0; p < V; ++p) {
        float *x0 = x + (long)p * 3 * B, *v0 = v + (long)p * 3 * B;
        if (free[p] == 0.0f) {
            const float *t0 = grasp0 + (long)p * 3 * B, *t1 = grasp1 + (long)p * 3 * B;
            for (int i = 0; i < 3 * B; ++i) {
                x0[i] = t0[i] + s * (t1[i] - t0[i]);
                v0[i] = 0.0f;
            }
            continue;
        }
        for (int c = 0; c < 3; ++c)
            for (int b = 0; b < B; ++b) {
                float vb = v0[c * B + b] * decay[b] - (c == 2 ? gravity_h : 0.0f);
                v0[c * B + b] = vb;
                x0[c * B + b] += vb * h;
            }
    }
    /* Sweep: the constraints in colour order, each row (a, q, e, pinned end: 0 none, 1 a,
     * 2 q); the colours share no vertex, so this is the graph-coloured Gauss-Seidel sweep. */
    for (int i = 0; i < m; ++i) {
        const int *row = table + 4 * i;
        const int a = row[0], q = row[1], pin = row[3];
        const long e = row[2];
        float *a0 = x + (long)a * 3 * B, *q0 = x + (long)q * 3 * B;
        const float *wa = w + (long)a * B, *wq = w + (long)q * B;
        if (pin == 0)
            project(B, a0, a0 + B, a0 + 2 * B, q0, q0 + B, q0 + 2 * B, wa, wq,
                    inv_denom + e * B, rest + e * B);
        else
            project_pinned(B, a0, q0, wa, wq, inv_denom + e * B, rest + e * B,
                           pin == 1 ? a0 : q0, pin == 1 ? -1.0f : 1.0f, origin, react);
    }
    project_pads(B, S, pads, pad_inv_denom, w, grasp0, grasp1, s, origin, x, react);

    /* Collision with Coulomb friction against the static arm: push out along the nearest
     * capsule's normal, cancel tangential slip since the substep's start up to mu * push. */
    float best[CHUNK], dbest[3][CHUNK];
    for (int p = 0; p < V; ++p) {
        if (free[p] == 0.0f || !near[p]) continue;
        const long o = (long)p * 3 * B;
        for (int b0 = 0; b0 < B; b0 += CHUNK) {
            const int nb = B - b0 < CHUNK ? B - b0 : CHUNK;
            float *x0 = x + o + b0, *x1 = x0 + B, *x2 = x1 + B;
            nearest_capsule(B, C, b0, nb, capsules, x0, x1, x2, best, dbest);
            const float *p0 = x_prev + o + b0, *p1 = p0 + B, *p2 = p1 + B;
            float *c0 = contact + o + b0, *c1 = c0 + B, *c2 = c1 + B;
            const float *mu = friction + b0;
            for (int b = 0; b < nb; ++b) {
                const float depth = thickness - best[b];
                if (!(depth > 0.0f)) continue;
                float dist = sqrtf(dbest[0][b] * dbest[0][b] + dbest[1][b] * dbest[1][b] +
                                   dbest[2][b] * dbest[2][b]);
                dist = dist > 1e-9f ? dist : 1e-9f;
                const float n0 = dbest[0][b] / dist, n1 = dbest[1][b] / dist,
                            n2 = dbest[2][b] / dist;
                const float o0 = x0[b] + depth * n0, o1 = x1[b] + depth * n1,
                            o2 = x2[b] + depth * n2;
                const float s0 = o0 - p0[b], s1 = o1 - p1[b], s2 = o2 - p2[b];
                const float sn = s0 * n0 + s1 * n1 + s2 * n2;
                const float t0 = s0 - sn * n0, t1 = s1 - sn * n1, t2 = s2 - sn * n2;
                float slip = sqrtf(t0 * t0 + t1 * t1 + t2 * t2);
                slip = slip > 1e-12f ? slip : 1e-12f;
                const float limit = mu[b] * depth;
                const float factor = slip <= limit ? 1.0f : limit / slip;
                const float e0 = o0 - factor * t0, e1 = o1 - factor * t1, e2 = o2 - factor * t2;
                c0[b] -= e0 - x0[b];
                c1[b] -= e1 - x1[b];
                c2[b] -= e2 - x2[b];
                x0[b] = e0;
                x1[b] = e1;
                x2[b] = e2;
            }
        }
    }
    const float inv_h = 1.0f / h;
    for (long i = 0; i < VB; ++i) v[i] = (x[i] - x_prev[i]) * inv_h;
}

/* Broad phase, once per step: near[p] = 1 where vertex p is, in some env, within the contact
 * thickness plus the distance it can travel in this step (reach) of the arm; the substeps test
 * only those vertices against the capsules. */
static void broad_phase(int V, int B, int C, const float *capsules, const float *x,
                        float limit, unsigned char *near) {
    float best[CHUNK], dbest[3][CHUNK];
    for (int p = 0; p < V; ++p) {
        const float *x0 = x + (long)p * 3 * B;
        near[p] = 0;
        for (int b0 = 0; b0 < B && !near[p]; b0 += CHUNK) {
            const int nb = B - b0 < CHUNK ? B - b0 : CHUNK;
            nearest_capsule(B, C, b0, nb, capsules, x0 + b0, x0 + B + b0, x0 + 2 * B + b0,
                            best, dbest);
            for (int b = 0; b < nb; ++b) near[p] |= best[b] < limit;
        }
    }
}

/* A whole step: `substeps` substeps of length h (scratch: (V, 3, B) and (3, B) floats). */
void xpbd_step(int V, int B, int m, const int *table,
               const float *inv_denom, const float *rest, const float *w, const float *free,
               int S, const int *pads, const float *pad_inv_denom,
               const float *grasp0, const float *grasp1, const float *origin0,
               const float *origin1, int substeps, float h, float gravity_h, const float *decay,
               const float *friction, float thickness, int C, const float *capsules, float *x,
               float *v, float *x_prev, float *origin, float *contact, float *react) {
    /* How far a free vertex can travel in this step: three times the fastest speed now, plus
     * 2 cm (pinned vertices never collide). One 10 ms step changes the cloth's speed by far
     * less than that: what the torch reference, which tests every vertex, checks. */
    float vmax = 0.0f;
    for (long i = 0; i < (long)V * 3 * B; ++i) vmax = fmaxf(vmax, fabsf(v[i]));
    const float reach = 3.0f * sqrtf(3.0f) * vmax * h * substeps + 0.02f;
    unsigned char near[V];
    broad_phase(V, B, C, capsules, x, thickness + reach, near);
    for (int k = 1; k <= substeps; ++k)
        substep(V, B, m, table, inv_denom, rest, w, free, S, pads, pad_inv_denom, grasp0,
                grasp1, origin0, origin1, (float)k / (float)substeps, h, gravity_h, decay,
                friction, thickness, C, capsules, near, x, v, x_prev, origin, contact, react);
}
