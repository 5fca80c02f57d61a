/* One plant step of controller.plant.MujocoPlant in C: the Python step
 * (PlantBase.step, MujocoPlant._advance and MujocoPlant.contact) made one
 * call, because at 1 kHz its twenty-odd small numpy operations cost several
 * times MuJoCo's own step.
 *
 * The same operations in the same order as the Python step, compiled without
 * floating-point contraction (-ffp-contract=off): the two give bit-identical
 * trajectories (tests/test_plant.py holds them against each other).
 *
 *   commanded = min(max(u, u_min), u_max)            saturated if any entry moved
 *   applied   = commanded, latency_steps steps late   (a ring buffer of commands)
 *   applied   = min(max(applied + noise, u_min), u_max)   (noise drawn in Python)
 *   ctrl      = applied (or applied / ctrl_scale at actuator_ids)
 *   a push    = a force push / dt on the base body for this one step
 *   mj_step; the divergence tests on qacc and on the new state x
 *   force[k]  = (normal, tangential) ground force on contact k, summed over its contacts
 *   height[k] = contact k's height, the planner's phi(q) (CasADi-generated)
 *
 * The CasADi code of contact_heights(q) -> height[K] comes before this file
 * when it is built (controller.plant.NativeStep).
 */
#include <math.h>
#include <mujoco/mujoco.h>

#define CIDDP_MAX_VALUE 1e10  /* controller.plant.MAX_VALUE: beyond this a value has diverged */

enum { STEP_OK = 0, CONTROL_NOT_FINITE = 1, ACCELERATION_DIVERGED = 2, STATE_DIVERGED = 3 };

/* Everything one plant needs, bound once (controller.plant.NativeStep._Context: same fields, same order). */
typedef struct {
  const mjModel *m;
  mjData *d;
  int nu, nq, n_contacts, dim;  /* dim: 2 planar (force (n, x), push (x, z)), 3 (n, x, y), (x, y, z) */
  int identity;            /* qpos / qvel are the planner's q / qd: no gather, no signs */
  int plain_ctrl;          /* ctrl = applied; else ctrl[actuator_ids] = applied / ctrl_scale */
  int base_body;
  int latency_steps;       /* length of the command queue */
  int queue_head;          /* the oldest command in the queue */
  int has_noise, has_push; /* set by the caller for this step */
  int saturated;           /* out: a commanded entry was clipped this step */
  const int *qpos_index, *dof_index, *actuator_ids;
  const int *geom_contact; /* [ngeom]: the contact a geom belongs to, -1 for none */
  const double *signs, *ctrl_scale, *u_min, *u_max;
  const double *u;         /* [nu] the commanded control */
  const double *noise;     /* [nu] this step's actuator noise */
  const double *push;      /* [2] this step's push force (x, z), N */
  double *queue;           /* [latency_steps, nu] */
  double *applied;         /* [nu] out */
  double *x;               /* [2 nq] out: the state after the step */
  double *force;           /* [K, 2] out */
  double *height;          /* [K] out */
  double *q_work;          /* [nq] */
  double *heights_w;       /* the CasADi function's work array */
  long long *heights_iw;
} Context;

static double clip(double v, double lo, double hi) {
  /* numpy's minimum(maximum(v, lo), hi) for finite values */
  v = v >= lo ? v : lo;
  return v <= hi ? v : hi;
}

static double squared_norm(const double *v, int n) {
  double s = 0.0;
  for (int i = 0; i < n; i++) s += v[i] * v[i];
  return s;
}

static void read_state(const Context *c, double *x) {
  const mjData *d = c->d;
  for (int i = 0; i < c->nq; i++) {
    if (c->identity) {
      x[i] = d->qpos[i];
      x[c->nq + i] = d->qvel[i];
    } else {
      x[i] = c->signs[i] * d->qpos[c->qpos_index[i]];
      x[c->nq + i] = c->signs[i] * d->qvel[c->dof_index[i]];
    }
  }
}

/* Ground force on each contact over the last step and each contact point's height now. */
void ciddp_read_contact(Context *c) {
  const mjModel *m = c->m;
  mjData *d = c->d;
  int dim = c->dim;
  for (int k = 0; k < dim * c->n_contacts; k++) c->force[k] = 0.0;
  if (c->n_contacts == 0) return;
  double f[6];
  for (int i = 0; i < d->ncon; i++) {
    const mjContact *con = d->contact + i;
    if (con->efc_address < 0) continue;
    int g1 = con->geom[0], g2 = con->geom[1];  /* -1 for a flex */
    int k1 = g1 >= 0 ? c->geom_contact[g1] : -1, k2 = g2 >= 0 ? c->geom_contact[g2] : -1;
    int k = k2 >= 0 ? k2 : k1;
    if (k < 0) continue;
    mj_contactForce(m, d, i, f);
    const double *a = con->frame;  /* rows: normal, tangent 1, tangent 2 */
    double sign = k2 >= 0 ? 1.0 : -1.0;  /* the force acts on geom 2 along +normal */
    c->force[dim * k] += sign * (f[0] * a[2] + f[1] * a[5] + f[2] * a[8]);
    c->force[dim * k + 1] += sign * (f[0] * a[0] + f[1] * a[3] + f[2] * a[6]);
    if (dim == 3) c->force[dim * k + 2] += sign * (f[0] * a[1] + f[1] * a[4] + f[2] * a[7]);
  }
  for (int i = 0; i < c->nq; i++)
    c->q_work[i] = c->identity ? d->qpos[i] : c->signs[i] * d->qpos[c->qpos_index[i]];
  const double *arg[1] = {c->q_work};
  double *res[1] = {c->height};
  contact_heights(arg, res, c->heights_iw, c->heights_w, 0);
}

int ciddp_plant_step(Context *c) {
  const mjModel *m = c->m;
  mjData *d = c->d;
  int nu = c->nu;
  double commanded[nu > 0 ? nu : 1], applied[nu > 0 ? nu : 1];  /* a variable-length array may not be empty */
  c->saturated = 0;
  if (!isfinite(squared_norm(c->u, nu))) return CONTROL_NOT_FINITE;
  for (int i = 0; i < nu; i++) {
    commanded[i] = clip(c->u[i], c->u_min[i], c->u_max[i]);
    if (commanded[i] != c->u[i]) c->saturated = 1;
  }
  if (c->latency_steps > 0) {  /* the oldest command out, this one in */
    double *slot = c->queue + c->queue_head * nu;
    for (int i = 0; i < nu; i++) {
      applied[i] = slot[i];
      slot[i] = commanded[i];
    }
    c->queue_head = (c->queue_head + 1) % c->latency_steps;
  } else {
    for (int i = 0; i < nu; i++) applied[i] = commanded[i];
  }
  if (c->has_noise)
    for (int i = 0; i < nu; i++) applied[i] = clip(applied[i] + c->noise[i], c->u_min[i], c->u_max[i]);
  for (int i = 0; i < nu; i++) {
    c->applied[i] = applied[i];
    if (c->plain_ctrl) d->ctrl[i] = applied[i];
    else d->ctrl[c->actuator_ids[i]] = applied[i] / c->ctrl_scale[i];
  }
  double *push = d->xfrc_applied + 6 * c->base_body;
  if (c->has_push) {
    push[0] = c->push[0];
    if (c->dim == 3) {
      push[1] = c->push[1];
      push[2] = c->push[2];
    } else {
      push[2] = c->push[1];
    }
  }
  mj_step(m, d);
  if (c->has_push)
    for (int i = 0; i < 6; i++) push[i] = 0.0;
  if (!(squared_norm(d->qacc, m->nv) < CIDDP_MAX_VALUE * CIDDP_MAX_VALUE)) return ACCELERATION_DIVERGED;
  read_state(c, c->x);
  if (!(squared_norm(c->x, 2 * c->nq) < CIDDP_MAX_VALUE * CIDDP_MAX_VALUE)) return STATE_DIVERGED;
  ciddp_read_contact(c);
  return STEP_OK;
}
