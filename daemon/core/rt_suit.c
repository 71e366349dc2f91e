#include "rt_suit.h"

#include "rt_math.h"
#include "rt_metrics.h"
#include "rt_pose.h"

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
