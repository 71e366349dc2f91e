#include "rt_suit.h"

#include "rt_math.h"
#include "rt_metrics.h"
#include "rt_pose.h"
#include "rt_sensor_model.h"

#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <time.h>

/* The default layout: body sites, each with the joint names it has in the
 * skeleton families we know (first match wins, case-insensitive). The
 * order matters where a name means different things in two families:
 * MotionBuilder's LeftShoulder is the collar bone, 3ds Max's is the upper
 * arm, so LeftArm is tried first. */
#define SITE_NAMES 6
static const char *const default_sites[][SITE_NAMES] = {
	{"Hips", "hip", "pelvis"},
	{"Spine1", "Chest2", "Chest", "chest", "spine2"},
	{"Head", "head"},
	{"LeftArm", "LeftShoulder", "UpperArm_L", "lShldr", "LeftUpperArm"},
	{"LeftForeArm", "LeftElbow", "LowerArm_L", "lForeArm", "LeftLowerArm"},
	{"LeftHand", "LeftWrist", "Hand_L", "lHand"},
	{"RightArm", "RightShoulder", "UpperArm_R", "rShldr", "RightUpperArm"},
	{"RightForeArm", "RightElbow", "LowerArm_R", "rForeArm", "RightLowerArm"},
	{"RightHand", "RightWrist", "Hand_R", "rHand"},
	{"LeftUpLeg", "LeftHip", "UpperLeg_L", "lThigh", "LeftUpperLeg"},
	{"LeftLeg", "LeftKnee", "LowerLeg_L", "lShin", "LeftLowerLeg"},
	{"LeftFoot", "LeftAnkle", "Foot_L", "lFoot"},
	{"LeftToeBase", "LeftToe", "Toes_L", "LeftToes"},
	{"RightUpLeg", "RightHip", "UpperLeg_R", "rThigh", "RightUpperLeg"},
	{"RightLeg", "RightKnee", "LowerLeg_R", "rShin", "RightLowerLeg"},
	{"RightFoot", "RightAnkle", "Foot_R", "rFoot"},
	{"RightToeBase", "RightToe", "Toes_R", "RightToes"},
};
#define NSITES ((int)(sizeof default_sites / sizeof default_sites[0]))

static int find_ci(const rt_skeleton *s, const char *name)
{
	for (int j = 0; j < s->njoints; j++)
		if (strcasecmp(s->joints[j].name, name) == 0)
			return j;
	return -1;
}

int rt_suit_node_of(const rt_suit *s, int joint)
{
	for (int i = 0; i < s->nnodes; i++)
		if (s->node_joint[i] == joint)
			return i;
	return -1;
}

static int add_node(rt_suit *s, int joint, const char *what, rt_err *err)
{
	int i = rt_suit_node_of(s, joint);
	if (i >= 0)
		return i;
	if (s->nnodes >= RT_SUIT_MAX_NODES)
		return rt_err_set(err, RT_ERR_LIMIT, "%s: more than %d suit nodes", what,
				  RT_SUIT_MAX_NODES);
	s->node_joint[s->nnodes] = joint;
	return s->nnodes++;
}

static int add_pair(rt_suit *s, int a, int b, const char *what, rt_err *err)
{
	if (a == b)
		return rt_err_set(err, RT_ERR_PARSE, "%s: a pair of a node with itself", what);
	if (a > b) {
		int t = a;
		a = b;
		b = t;
	}
	for (int k = 0; k < s->npairs; k++)
		if (s->pair[k][0] == a && s->pair[k][1] == b)
			return 0;
	if (s->npairs >= RT_SUIT_MAX_PAIRS)
		return rt_err_set(err, RT_ERR_LIMIT, "%s: more than %d pairs", what,
				  RT_SUIT_MAX_PAIRS);
	s->pair[s->npairs][0] = a;
	s->pair[s->npairs][1] = b;
	s->npairs++;
	return 0;
}

static void all_pairs(rt_suit *s)
{
	s->npairs = 0;
	for (int a = 0; a < s->nnodes; a++)
		for (int b = a + 1; b < s->nnodes; b++) {
			s->pair[s->npairs][0] = a;
			s->pair[s->npairs][1] = b;
			s->npairs++;
		}
}

static int node_by_name(rt_suit *s, const rt_skeleton *w, const char *name,
			const char *where, rt_err *err)
{
	int j = rt_skel_find(w, name);
	if (j < 0)
		return rt_err_set(err, RT_ERR_PARSE, "%s: no joint \"%s\" in the wearer's skeleton",
				  where, name);
	return add_node(s, j, where, err);
}

static char *trim(char *p)
{
	while (isspace((unsigned char)*p))
		p++;
	char *e = p + strlen(p);
	while (e > p && isspace((unsigned char)e[-1]))
		*--e = 0;
	return p;
}

static int layout_file(rt_suit *s, const rt_skeleton *w, const char *path, rt_err *err)
{
	FILE *f = fopen(path, "r");
	if (!f)
		return rt_err_set(err, RT_ERR_IO, "%s: %s", path, strerror(errno));
	char line[512];
	int lineno = 0, rc = 0, pairs = 0;
	while (!rc && fgets(line, sizeof line, f)) {
		lineno++;
		char where[600];
		snprintf(where, sizeof where, "%s:%d", path, lineno);
		if (!strchr(line, '\n') && !feof(f)) {
			rc = rt_err_set(err, RT_ERR_PARSE, "%s: line too long", where);
			break;
		}
		char *hash = strchr(line, '#');
		if (hash)
			*hash = 0;
		char *tok[3];
		int nt = 0;
		for (char *save = NULL, *t = strtok_r(line, " \t\r\n", &save); t;
		     t = strtok_r(NULL, " \t\r\n", &save)) {
			if (nt == 2) {
				rc = rt_err_set(err, RT_ERR_PARSE,
						"%s: expected a joint name or a pair of them", where);
				break;
			}
			tok[nt++] = t;
		}
		if (rc || nt == 0)
			continue;
		int a = node_by_name(s, w, tok[0], where, err);
		if (a < 0) {
			rc = a;
			break;
		}
		if (nt == 2) {
			int b = node_by_name(s, w, tok[1], where, err);
			if (b < 0) {
				rc = b;
				break;
			}
			rc = add_pair(s, a, b, where, err);
			pairs++;
		}
	}
	if (!rc && ferror(f))
		rc = rt_err_set(err, RT_ERR_IO, "%s: read error", path);
	fclose(f);
	if (rc)
		return rc;
	if (s->nnodes < 2)
		return rt_err_set(err, RT_ERR_PARSE, "%s: a layout needs at least two nodes", path);
	if (!pairs)
		all_pairs(s);
	return 0;
}

int rt_suit_layout(rt_suit *s, const rt_skeleton *w, const char *spec, rt_err *err)
{
	memset(s, 0, sizeof *s);
	if (!spec || !*spec)
		return rt_err_set(err, RT_ERR_PARSE, "empty suit layout");
	if (strcmp(spec, "default") == 0) {
		for (int i = 0; i < NSITES; i++) {
			int j = -1;
			for (int k = 0; k < SITE_NAMES && default_sites[i][k] && j < 0; k++)
				j = find_ci(w, default_sites[i][k]);
			if (j >= 0)
				add_node(s, j, "default layout", NULL);
		}
		if (s->nnodes < 4)
			return rt_err_set(err, RT_ERR_PARSE,
					  "default suit layout: only %d of its %d body sites found by name in this skeleton (give the nodes: --distances A,B,...)",
					  s->nnodes, NSITES);
		all_pairs(s);
		return 0;
	}
	if (spec[0] == '@') {
		int rc = layout_file(s, w, spec + 1, err);
		if (rc)
			memset(s, 0, sizeof *s);
		return rc;
	}
	char buf[4096];
	if (strlen(spec) >= sizeof buf)
		return rt_err_set(err, RT_ERR_LIMIT, "suit layout too long");
	strcpy(buf, spec);
	int rc = 0;
	for (char *save = NULL, *t = strtok_r(buf, ",", &save); t && !rc;
	     t = strtok_r(NULL, ",", &save)) {
		char *name = trim(t);
		int a = node_by_name(s, w, name, "suit layout", err);
		if (a < 0)
			rc = a;
	}
	if (!rc && s->nnodes < 2)
		rc = rt_err_set(err, RT_ERR_PARSE, "suit layout \"%s\": a layout needs at least two nodes",
				spec);
	if (rc) {
		memset(s, 0, sizeof *s);
		return rc;
	}
	all_pairs(s);
	return 0;
}

int rt_suit_anchors(rt_suit *s, const char *spec, double units_per_m, rt_err *err)
{
	if (!(units_per_m > 0) || !isfinite(units_per_m))
		return rt_err_set(err, RT_ERR_INVALID, "anchors: invalid unit scale");
	s->nanchors = 0;
	if (!spec || !*spec)
		return rt_err_set(err, RT_ERR_PARSE, "empty anchor list");
	if (strcmp(spec, "default") == 0) {
		static const double room[4][3] = {
			{-3, 2.5, -3}, {3, 0.5, -3}, {3, 2.5, 3}, {-3, 0.5, 3}};
		for (int k = 0; k < 4; k++)
			for (int i = 0; i < 3; i++)
				s->anchor[k][i] = room[k][i] * units_per_m;
		s->nanchors = 4;
		return 0;
	}
	const char *p = spec;
	while (*p) {
		if (s->nanchors >= RT_MAX_ANCHORS)
			return rt_err_set(err, RT_ERR_LIMIT, "anchors \"%s\": more than %d", spec,
					  RT_MAX_ANCHORS);
		double v[3];
		for (int i = 0; i < 3; i++) {
			char *end;
			errno = 0;
			v[i] = strtod(p, &end);
			if (end == p || errno || !isfinite(v[i]))
				return rt_err_set(err, RT_ERR_PARSE,
						  "anchors \"%s\": anchor %d: expected x,y,z in metres",
						  spec, s->nanchors + 1);
			p = end;
			while (*p == ' ')
				p++;
			if (i < 2) {
				if (*p != ',')
					return rt_err_set(err, RT_ERR_PARSE,
							  "anchors \"%s\": anchor %d: expected x,y,z in metres",
							  spec, s->nanchors + 1);
				p++;
			}
		}
		if (*p == ';')
			p++;
		else if (*p)
			return rt_err_set(err, RT_ERR_PARSE,
					  "anchors \"%s\": expected ';' between anchors", spec);
		for (int i = 0; i < 3; i++)
			s->anchor[s->nanchors][i] = v[i] * units_per_m;
		s->nanchors++;
	}
	if (s->nanchors == 0)
		return rt_err_set(err, RT_ERR_PARSE, "empty anchor list");
	return 0;
}

/* ------------------------------------------------------------- random */

static uint64_t splitmix64(uint64_t *x)
{
	uint64_t z = (*x += 0x9e3779b97f4a7c15ull);
	z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
	z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
	return z ^ (z >> 31);
}

void rt_suit_rng_seed(rt_suit_rng *g, uint64_t seed)
{
	for (int i = 0; i < 4; i++)
		g->s[i] = splitmix64(&seed);
	g->have_spare = 0;
	g->spare = 0;
}

static inline uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

static uint64_t xoshiro(rt_suit_rng *g)
{
	uint64_t *s = g->s;
	uint64_t r = rotl(s[1] * 5, 7) * 9, t = s[1] << 17;
	s[2] ^= s[0];
	s[3] ^= s[1];
	s[1] ^= s[2];
	s[0] ^= s[3];
	s[2] ^= t;
	s[3] = rotl(s[3], 45);
	return r;
}

double rt_suit_rng_uniform(rt_suit_rng *g) { return (double)(xoshiro(g) >> 11) * 0x1.0p-53; }

double rt_suit_rng_gauss(rt_suit_rng *g)
{
	if (g->have_spare) {
		g->have_spare = 0;
		return g->spare;
	}
	/* Marsaglia's polar method */
	double u, v, q;
	do {
		u = 2 * rt_suit_rng_uniform(g) - 1;
		v = 2 * rt_suit_rng_uniform(g) - 1;
		q = u * u + v * v;
	} while (q >= 1 || q == 0);
	double f = sqrt(-2 * log(q) / q);
	g->spare = v * f;
	g->have_spare = 1;
	return u * f;
}

static int measure_one(rt_suit_rng *g, double sigma, double dropout, double truth, int a,
		       int b, rt_dist_meas *out)
{
	/* draw both numbers always, so a run's noise does not depend on
	 * which measurements were dropped */
	double drop = rt_suit_rng_uniform(g), n = rt_suit_rng_gauss(g);
	if (drop < dropout)
		return 0;
	double d = truth + sigma * n;
	out->a = a;
	out->b = b;
	out->d = d > 0 ? d : 0;
	out->conf = 1;
	return 1;
}

int rt_suit_measure(const rt_suit *s, const double (*pos)[3], double sigma,
		    double dropout, rt_suit_rng *g, rt_dist_meas *out, int cap)
{
	int n = 0;
	for (int k = 0; k < s->npairs && n < cap; k++) {
		int ja = s->node_joint[s->pair[k][0]], jb = s->node_joint[s->pair[k][1]];
		double t = sqrt((pos[ja][0] - pos[jb][0]) * (pos[ja][0] - pos[jb][0]) +
				(pos[ja][1] - pos[jb][1]) * (pos[ja][1] - pos[jb][1]) +
				(pos[ja][2] - pos[jb][2]) * (pos[ja][2] - pos[jb][2]));
		n += measure_one(g, sigma, dropout, t, ja, jb, &out[n]);
	}
	for (int k = 0; k < s->nanchors; k++)
		for (int i = 0; i < s->nnodes && n < cap; i++) {
			int j = s->node_joint[i];
			const double *A = s->anchor[k];
			double t = sqrt((pos[j][0] - A[0]) * (pos[j][0] - A[0]) +
					(pos[j][1] - A[1]) * (pos[j][1] - A[1]) +
					(pos[j][2] - A[2]) * (pos[j][2] - A[2]));
			n += measure_one(g, sigma, dropout, t, j, RT_ANCHOR_NODE(k), &out[n]);
		}
	return n;
}

/* ------------------------------------------------------------ evaluation */

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return (x > y) - (x < y);
}

/* mean distance between a and b (n points) after the best rigid fit of a
 * onto b (rotation without reflection, translation) */
static double aligned_error(int n, const double (*a)[3], const double (*b)[3], double *acc)
{
	double ca[3] = {0, 0, 0}, cb[3] = {0, 0, 0};
	for (int i = 0; i < n; i++) {
		for (int k = 0; k < 3; k++) {
			ca[k] += a[i][k] / n;
			cb[k] += b[i][k] / n;
		}
	}
	double ac[RT_MAX_JOINTS][3], bc[RT_MAX_JOINTS][3], q[4];
	for (int i = 0; i < n; i++)
		for (int k = 0; k < 3; k++) {
			ac[i][k] = a[i][k] - ca[k];
			bc[i][k] = b[i][k] - cb[k];
		}
	rt_best_rotation(n, (const double(*)[3])ac, (const double(*)[3])bc, NULL, q);
	double e = 0;
	for (int i = 0; i < n; i++) {
		double v[3];
		rt_qrot(v, q, ac[i]);
		double d = rt_v3dist(v, bc[i]);
		e += d;
		if (acc)
			acc[i] += d;
	}
	return e / n;
}

int rt_suit_evaluate(const rt_rig *rig, const rt_retarget_opts *o, const rt_suit *suit,
		     const double *motion, int nframes, double frame_time, double sigma,
		     double dropout, uint64_t seed, double metres_per_unit,
		     rt_suit_eval *out, rt_err *err)
{
	rt_noise_spec ns = {RT_NOISE_GAUSS, sigma, dropout, 1 / metres_per_unit, frame_time, seed};
	return rt_suit_evaluate_model(rig, o, suit, motion, nframes, frame_time, &ns,
				      metres_per_unit, out, err);
}

/* this thread's CPU time: a frame's cost without the time other work
 * on a loaded machine took the CPU away */
static int64_t cpu_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
	return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

/* rigid fit of a onto b (n points, centroids, no reflection) into o */
static void fit_onto(int n, const double (*a)[3], const double (*b)[3], double (*o)[3])
{
	double ca[3] = {0, 0, 0}, cb[3] = {0, 0, 0};
	for (int i = 0; i < n; i++)
		for (int k = 0; k < 3; k++) {
			ca[k] += a[i][k] / n;
			cb[k] += b[i][k] / n;
		}
	double ac[RT_MAX_POINTS][3], bc[RT_MAX_POINTS][3], q[4];
	for (int i = 0; i < n; i++)
		for (int k = 0; k < 3; k++) {
			ac[i][k] = a[i][k] - ca[k];
			bc[i][k] = b[i][k] - cb[k];
		}
	rt_best_rotation(n, (const double(*)[3])ac, (const double(*)[3])bc, NULL, q);
	for (int i = 0; i < n; i++) {
		rt_qrot(o[i], q, ac[i]);
		rt_v3add(o[i], o[i], cb);
	}
}

int rt_suit_evaluate_model(const rt_rig *rig, const rt_retarget_opts *o, const rt_suit *suit,
			   const double *motion, int nframes, double frame_time,
			   const rt_noise_spec *nspec, double metres_per_unit,
			   rt_suit_eval *out, rt_err *err)
{
	memset(out, 0, sizeof *out);
	if (nframes <= 0)
		return rt_err_set(err, RT_ERR_INVALID, "no frames to evaluate");
	static rt_sensor sensor; /* large; not reentrant (a tool's) */
	int rc = rt_sensor_init(&sensor, suit, &rig->src, nspec, err);
	if (rc)
		return rc;
	rt_retargeter rp, rd;
	rc = rt_retargeter_init(&rp, rig, o, err);
	if (rc)
		return rc;
	rc = rt_retargeter_init(&rd, rig, o, err);
	if (rc) {
		rt_retargeter_free(&rp);
		return rc;
	}
	rc = rt_retargeter_set_anchors(&rd, suit->nanchors, (const double(*)[3])suit->anchor, err);
	if (!rc)
		rc = rt_retargeter_set_frame_time(&rd, frame_time > 0 ? frame_time : 0, err);
	const int nt = rig->tgt.nchannels, ns = rig->src.nchannels, np = rig->np;
	const int j0 = rig->dummy_root ? 1 : 0, nj = rig->tgt.njoints - j0;
	double *fp = calloc((size_t)nt, sizeof(double)), *fd = calloc((size_t)nt, sizeof(double));
	double *al = calloc((size_t)nframes, sizeof(double)), *un = calloc((size_t)nframes, sizeof(double));
	rt_dist_meas *m = calloc(RT_SUIT_MAX_MEAS, sizeof *m);
	double(*pos)[3] = calloc(RT_MAX_JOINTS, sizeof *pos);
	double(*jp)[3] = calloc(RT_MAX_JOINTS, sizeof *jp);
	double(*jd)[3] = calloc(RT_MAX_JOINTS, sizeof *jd);
	double(*te)[3] = calloc(RT_MAX_JOINTS, sizeof *te);
	double(*pp)[3] = calloc((size_t)np, sizeof *pp);
	double(*pd)[3] = calloc((size_t)np, sizeof *pd);
	double(*pa)[3] = calloc((size_t)np, sizeof *pa);
	/* every frame's joints of both, for the jitter and the lag */
	double(*hp)[3] = calloc((size_t)nframes * (size_t)nj, sizeof *hp);
	double(*hd)[3] = calloc((size_t)nframes * (size_t)nj, sizeof *hd);
	double *tp = calloc((size_t)nframes, sizeof(double));
	double *td = calloc((size_t)nframes, sizeof(double));
	if (!rc && (!fp || !fd || !al || !un || !m || !pos || !jp || !jd || !te || !pp || !pd ||
		    !pa || !hp || !hd || !tp || !td))
		rc = rt_err_set(err, RT_ERR_NOMEM, "out of memory for the evaluation");
	long links = 0;
	for (int f = 0; f < nframes && !rc; f++) {
		const double *sf = motion + (size_t)f * ns;
		int64_t t = (int64_t)((double)f * frame_time * 1e9);
		int64_t c0 = cpu_ns();
		rc = rt_retarget_frame(&rp, sf, fp, NULL);
		tp[f] = (double)(cpu_ns() - c0) * 1e-3;
		if (rc) {
			rt_err_set(err, rc, "frame %d: the position retargeter refused it", f);
			break;
		}
		rt_skel_fk(&rig->src, sf, pos, NULL, NULL);
		int n = rt_sensor_measure(&sensor, suit, (const double(*)[3])pos, m, RT_SUIT_MAX_MEAS);
		links += suit->npairs + suit->nnodes * suit->nanchors;
		rt_frame_stats st;
		c0 = cpu_ns();
		rc = rt_retarget_distances(&rd, m, n, t, fd, &st, err);
		td[f] = (double)(cpu_ns() - c0) * 1e-3;
		if (rc)
			break;
		out->solve_us_mean += st.solve_us;
		out->pairs_mean += st.pairs_measured;
		out->flips += st.flips_repaired;
		out->anchored_frames += st.anchored;
		rt_skel_fk(&rig->tgt, fp, jp, NULL, te);
		rt_rig_tgt_points(rig, (const double(*)[3])jp, (const double(*)[3])te, pp);
		rt_skel_fk(&rig->tgt, fd, jd, NULL, te);
		rt_rig_tgt_points(rig, (const double(*)[3])jd, (const double(*)[3])te, pd);
		fit_onto(np, (const double(*)[3])pd, (const double(*)[3])pp, pa);
		if (rt_metrics_any_mirrored(rig, (const double(*)[3])pp, (const double(*)[3])pa))
			out->mirrored_frames++;
		memcpy(hp + (size_t)f * nj, jp + j0, sizeof(double[3]) * (size_t)nj);
		memcpy(hd + (size_t)f * nj, jd + j0, sizeof(double[3]) * (size_t)nj);
		double e = 0;
		for (int j = j0; j < rig->tgt.njoints; j++)
			e += rt_v3dist(jp[j], jd[j]);
		un[f] = e / nj * metres_per_unit;
		al[f] = aligned_error(nj, (const double(*)[3])(jd + j0), (const double(*)[3])(jp + j0), out->joint_err + j0) *
			metres_per_unit;
	}
	if (!rc) {
		out->frames = nframes;
		out->blocked = links ? (double)sensor.blocked / (double)links : 0;
		for (int f = 0; f < nframes; f++) {
			out->aligned_mean += al[f] / nframes;
			out->unaligned_mean += un[f] / nframes;
		}
		out->solve_us_mean /= nframes;
		for (int j = 0; j < rig->tgt.njoints; j++)
			out->joint_err[j] *= metres_per_unit / nframes;
		out->pairs_mean /= nframes;
		qsort(al, (size_t)nframes, sizeof(double), cmp_double);
		qsort(un, (size_t)nframes, sizeof(double), cmp_double);
		int i95 = (int)(0.95 * (nframes - 1));
		out->aligned_p95 = al[i95];
		out->unaligned_p95 = un[i95];
		double *tt[2] = {tp, td}, *o2[2] = {out->pos_us, out->dist_us};
		for (int w = 0; w < 2; w++) {
			o2[w][2] = tt[w][0];
			if (nframes > 1) {
				qsort(tt[w] + 1, (size_t)nframes - 1, sizeof(double), cmp_double);
				o2[w][0] = tt[w][1 + (int)(0.5 * (nframes - 2))];
				o2[w][1] = tt[w][1 + (int)(0.99 * (nframes - 2))];
			}
		}
		/* jitter: mean second difference of the joints, ours / theirs */
		double ap = 0, ad = 0;
		for (int f = 2; f < nframes; f++)
			for (int j = 0; j < nj; j++) {
				const double *a0 = hp[(size_t)f * nj + j], *a1 = hp[(size_t)(f - 1) * nj + j],
					     *a2 = hp[(size_t)(f - 2) * nj + j];
				const double *b0 = hd[(size_t)f * nj + j], *b1 = hd[(size_t)(f - 1) * nj + j],
					     *b2 = hd[(size_t)(f - 2) * nj + j];
				double va[3], vb[3];
				for (int i = 0; i < 3; i++) {
					va[i] = a0[i] - 2 * a1[i] + a2[i];
					vb[i] = b0[i] - 2 * b1[i] + b2[i];
				}
				ap += rt_v3norm(va);
				ad += rt_v3norm(vb);
			}
		out->jitter_ratio = ap > 0 ? ad / ap : 1;
		/* the lag: ours at f against theirs at f - L, L in quarter
		 * frames (linear interpolation), after a rigid fit */
		double best = INFINITY;
		for (int l4 = 0; l4 <= 16; l4++) {
			double L = l4 / 4.0, e = 0;
			int cnt = 0;
			for (int f = 8; f < nframes; f += 1 + nframes / 2000) {
				double (*x)[3] = (double(*)[3])jp; /* scratch */
				int f0 = f - (int)ceil(L);
				double a = ceil(L) - L; /* weight of frame f0 + 1 */
				for (int j = 0; j < nj; j++)
					for (int i = 0; i < 3; i++)
						x[j][i] = (1 - a) * hp[(size_t)f0 * nj + j][i] +
							  a * hp[(size_t)(f0 + 1 < nframes ? f0 + 1 : f0) * nj + j][i];
				e += aligned_error(nj, (const double(*)[3])(hd + (size_t)f * nj),
						   (const double(*)[3])x, NULL);
				cnt++;
			}
			e = cnt ? e / cnt : 0;
			if (e < best - 1e-12) {
				best = e;
				out->latency_frames = L;
			}
		}
	}
	free(fp);
	free(fd);
	free(al);
	free(un);
	free(m);
	free(pos);
	free(jp);
	free(jd);
	free(te);
	free(pp);
	free(pd);
	free(pa);
	free(hp);
	free(hd);
	free(tp);
	free(td);
	rt_retargeter_free(&rp);
	rt_retargeter_free(&rd);
	return rc;
}
