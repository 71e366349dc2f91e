/* proportion-grid: retarget takes onto bodies of other proportions (legs,
 * arms, torso, short legs with short arms; or random proportions) and
 * measure, per take and body, what goes wrong: elbows or knees bent the
 * wrong way, pops, jitter against rotation transfer's, bone lengths, and
 * the close-pair (contact) error against rotation transfer's.
 *
 *   proportion-grid [--check] [--paper] [--cells LIST] [--random N]
 *                   [--seed S] [TAKE.bvh...]
 *
 * Without takes: every .bvh of the shared mocap folder and of the bundled
 * fixtures. --check exits 1 when a cell misses a goal (README "Proportion
 * grid"). The retargeter runs with default options and no wall-clock
 * deadline, so the figures do not depend on the machine's load.
 */
#include <dirent.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "rt_bvh.h"
#include "rt_metrics.h"
#include "rt_retarget.h"

#ifndef RT_BENCH_MOCAP
#define RT_BENCH_MOCAP ""
#endif
#ifndef RT_BENCH_FIXTURES
#define RT_BENCH_FIXTURES ""
#endif

/* Where rotation transfer breaks contacts: its close-pair error (mean
 * |d/tau out - d/tau source| over pairs >= 2 bones apart with source
 * d/tau < 0.1) is at least this; the EDM must then keep it to 1/3. */
#define GRID_BROKEN 0.01
#define GRID_JITTER 1.1
#define GRID_BONES 1e-9

/* The bone groups of a skeleton family: the joints whose leaving bones
 * make the left leg (thigh, shin), the right leg, the arms (upper arm,
 * forearm) and the torso (spine and chest). Absent joints are skipped. */
enum { G_LEGL, G_LEGR, G_ARML, G_ARMR, G_TORSO, G_N };
typedef struct family {
	const char *name;
	const char *j[G_N][4];
} family;

static const family families[] = {
	{"CMU mb",
	 {{"LeftUpLeg", "LeftLeg"},
	  {"RightUpLeg", "RightLeg"},
	  {"LeftArm", "LeftForeArm"},
	  {"RightArm", "RightForeArm"},
	  {"LowerBack", "Spine", "Spine1"}}},
	{"CMU 3dsMax",
	 {{"LeftHip", "LeftKnee"},
	  {"RightHip", "RightKnee"},
	  {"LeftShoulder", "LeftElbow"},
	  {"RightShoulder", "RightElbow"},
	  {"Chest", "Chest2"}}},
	{"Bandai",
	 {{"UpperLeg_L", "LowerLeg_L"},
	  {"UpperLeg_R", "LowerLeg_R"},
	  {"UpperArm_L", "LowerArm_L"},
	  {"UpperArm_R", "LowerArm_R"},
	  {"Spine", "Chest"}}},
	{"CMU Daz",
	 {{"lThigh", "lShin"},
	  {"rThigh", "rShin"},
	  {"lShldr", "lForeArm"},
	  {"rShldr", "rForeArm"},
	  {"abdomen", "chest"}}},
};

typedef struct body {
	char name[64];
	double f[G_N]; /* factor per group */
} body;

#define MAX_BODIES 64

static int grid_bodies(body *b)
{
	int n = 0;
	static const double legs[] = {0.6, 0.7, 0.8, 0.9, 1.1, 1.2, 1.3, 1.4};
	static const double arms[] = {0.7, 0.8, 0.9, 1.1, 1.2, 1.3, 1.4, 1.5};
	static const double torso[] = {0.8, 0.9, 1.1, 1.2, 1.3};
	for (size_t i = 0; i < sizeof legs / sizeof *legs; i++, n++) {
		for (int g = 0; g < G_N; g++)
			b[n].f[g] = g <= G_LEGR ? legs[i] : 1;
		snprintf(b[n].name, sizeof b[n].name, "legs x%.1f", legs[i]);
	}
	for (size_t i = 0; i < sizeof arms / sizeof *arms; i++, n++) {
		for (int g = 0; g < G_N; g++)
			b[n].f[g] = g == G_ARML || g == G_ARMR ? arms[i] : 1;
		snprintf(b[n].name, sizeof b[n].name, "arms x%.1f", arms[i]);
	}
	for (size_t i = 0; i < sizeof torso / sizeof *torso; i++, n++) {
		for (int g = 0; g < G_N; g++)
			b[n].f[g] = g == G_TORSO ? torso[i] : 1;
		snprintf(b[n].name, sizeof b[n].name, "torso x%.1f", torso[i]);
	}
	for (int g = 0; g < G_N; g++)
		b[n].f[g] = g == G_TORSO ? 1 : 0.7;
	snprintf(b[n].name, sizeof b[n].name, "legs x0.7 arms x0.7");
	return n + 1;
}

/* splitmix64 */
static double rnd(unsigned long long *s)
{
	unsigned long long z = (*s += 0x9e3779b97f4a7c15ULL);
	z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
	z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
	z ^= z >> 31;
	return (double)(z >> 11) / 9007199254740992.0;
}

/* Random bodies: each leg, each arm and the torso its own factor, uniform
 * in the grid's ranges (the two sides may differ). */
static int random_bodies(body *b, int n, unsigned long long seed)
{
	unsigned long long s = seed;
	for (int i = 0; i < n; i++) {
		b[i].f[G_LEGL] = 0.6 + 0.8 * rnd(&s);
		b[i].f[G_LEGR] = 0.6 + 0.8 * rnd(&s);
		b[i].f[G_ARML] = 0.7 + 0.8 * rnd(&s);
		b[i].f[G_ARMR] = 0.7 + 0.8 * rnd(&s);
		b[i].f[G_TORSO] = 0.8 + 0.5 * rnd(&s);
		snprintf(b[i].name, sizeof b[i].name, "L%.2f/%.2f A%.2f/%.2f T%.2f", b[i].f[0],
			 b[i].f[1], b[i].f[2], b[i].f[3], b[i].f[4]);
	}
	return n;
}

typedef struct cell {
	rt_quality e, r;
	long cuts;
	double seconds;
} cell;

static int measure(const rt_rig *rig, const rt_bvh *src, const rt_retarget_opts *o,
		   rt_quality *q)
{
	rt_err err;
	rt_retargeter rt;
	rt_metrics m;
	if (rt_retargeter_init(&rt, rig, o, &err) || rt_metrics_init(&m, rig, &err)) {
		fprintf(stderr, "proportion-grid: %s\n", err.msg);
		return -1;
	}
	double *out = calloc((size_t)rig->tgt.nchannels, sizeof(double));
	double(*pos)[3] = calloc(RT_MAX_JOINTS, sizeof *pos);
	double(*end)[3] = calloc(RT_MAX_JOINTS, sizeof *end);
	double(*sp)[3] = calloc((size_t)rig->np, sizeof *sp);
	double(*op)[3] = calloc((size_t)rig->np, sizeof *op);
	int rc = out && pos && end && sp && op ? 0 : -1;
	for (int f = 0; !rc && f < src->nframes; f++) {
		const double *sf = src->motion + (size_t)f * (size_t)src->skel.nchannels;
		if (rt_retarget_frame(&rt, sf, out, NULL)) {
			rc = -1;
			break;
		}
		rt_skel_fk(&src->skel, sf, pos, NULL, end);
		rt_rig_src_points(rig, (const double(*)[3])pos, (const double(*)[3])end, sp);
		rt_skel_fk(&rig->tgt, out, pos, NULL, end);
		rt_rig_tgt_points(rig, (const double(*)[3])pos, (const double(*)[3])end, op);
		rt_metrics_add(&m, (const double(*)[3])sp, (const double(*)[3])op);
	}
	rt_metrics_result(&m, q);
	rt_metrics_free(&m);
	rt_retargeter_free(&rt);
	free(out);
	free(pos);
	free(end);
	free(sp);
	free(op);
	return rc;
}

static const family *family_of(const rt_skeleton *s)
{
	for (size_t i = 0; i < sizeof families / sizeof *families; i++)
		if (rt_skel_find(s, families[i].j[G_LEGL][0]) >= 0 &&
		    rt_skel_find(s, families[i].j[G_ARML][1]) >= 0)
			return &families[i];
	return NULL;
}

static int apply_body(rt_skeleton *t, const family *fam, const body *b)
{
	rt_err err;
	for (int g = 0; g < G_N; g++)
		for (int k = 0; k < 4 && fam->j[g][k]; k++) {
			if (rt_skel_find(t, fam->j[g][k]) < 0 || b->f[g] == 1)
				continue;
			if (rt_skel_scale(t, fam->j[g][k], b->f[g], &err) < 0) {
				fprintf(stderr, "proportion-grid: %s\n", err.msg);
				return -1;
			}
		}
	return 0;
}

enum { GOAL_WRONG = 1, GOAL_POPS = 2, GOAL_JITTER = 4, GOAL_BONES = 8, GOAL_CONTACTS = 16 };
static const char *const goal_names[] = {"wrong", "pops", "jitter", "bones", "contacts"};

/* the goals of a cell (those in mask); fills why with the first missed */
static int goals_met(const cell *c, int mask, char *why, size_t n)
{
	const rt_quality *e = &c->e, *r = &c->r;
	double jr = r->jitter_ratio > 0 ? e->jitter_ratio / r->jitter_ratio : 1;
	if ((mask & GOAL_WRONG) && e->mirrored_frames)
		snprintf(why, n, "%ld wrong-way frames", e->mirrored_frames);
	else if ((mask & GOAL_POPS) && e->pop_frames)
		snprintf(why, n, "%ld pops", e->pop_frames);
	else if ((mask & GOAL_JITTER) && jr > GRID_JITTER)
		snprintf(why, n, "jitter %.3fx rotation transfer's", jr);
	else if ((mask & GOAL_BONES) && e->bone_err_max > GRID_BONES)
		snprintf(why, n, "bone error %.1e", e->bone_err_max);
	else if ((mask & GOAL_CONTACTS) && r->close_mean >= GRID_BROKEN &&
		 e->close_mean > r->close_mean / 3)
		snprintf(why, n, "close-pair error %.2fx rotation transfer's",
			 e->close_mean / r->close_mean);
	else
		return 1;
	return 0;
}

static int cmp_str(const void *a, const void *b)
{
	return strcmp(*(char *const *)a, *(char *const *)b);
}

static int list_dir(const char *dir, char **out, int max)
{
	int n = 0;
	DIR *d = dir && *dir ? opendir(dir) : NULL;
	if (!d)
		return 0;
	struct dirent *e;
	while ((e = readdir(d)) && n < max) {
		size_t l = strlen(e->d_name);
		if (l < 5 || strcmp(e->d_name + l - 4, ".bvh"))
			continue;
		char *p = malloc(strlen(dir) + l + 2);
		if (!p)
			break;
		sprintf(p, "%s/%s", dir, e->d_name);
		out[n++] = p;
	}
	closedir(d);
	qsort(out, (size_t)n, sizeof *out, cmp_str);
	return n;
}

static const char usage[] =
	"Usage: proportion-grid [--check] [--goals LIST] [--paper] [--bend-side W]\n"
	"                       [--cells LIST] [--random N [--seed S]] [--quiet] [TAKE.bvh...]\n"
	"\n"
	"Retarget each take onto bodies of other proportions and print, per take and\n"
	"body, the frames with an elbow or knee bent the wrong way, pops, the jitter\n"
	"ratio against rotation transfer's, the bone error and the close-pair error\n"
	"against rotation transfer's (retarget --report's figures).\n"
	"\n"
	"  --cells LIST   only these bodies of the grid (comma-separated indices, 0-based;\n"
	"                 --list shows them)\n"
	"  --random N     N random bodies instead of the grid: each leg, arm and the torso\n"
	"                 a factor of its own in the grid's ranges\n"
	"  --seed S       their seed (default 1)\n"
	"  --paper        the paper's solver (rt_retarget_opts_paper)\n"
	"  --bend-side W  the bend-side weight (rt_retarget_opts.bend_side; 0: off)\n"
	"  --check        exit 1 when a cell misses a goal (0 wrong-way frames, 0 pops,\n"
	"                 jitter <= 1.1x rotation transfer's, exact bones, close-pair\n"
	"                 error <= 1/3 of rotation transfer's where that is >= 0.01)\n"
	"  --goals LIST   check only these goals (comma-separated: wrong, pops, jitter,\n"
	"                 bones, contacts; default all)\n"
	"  --list         print the grid's bodies and exit\n"
	"Without takes: every .bvh in " RT_BENCH_MOCAP " and " RT_BENCH_FIXTURES ".\n";

int main(int argc, char **argv)
{
	int check = 0, paper = 0, nrand = 0, quiet = 0, goals = 31;
	double bend_side = -1;
	unsigned long long seed = 1;
	const char *cells = NULL;
	char *takes[256];
	int ntakes = 0;
	for (int i = 1; i < argc; i++) {
		const char *a = argv[i];
		if (!strcmp(a, "--check"))
			check = 1;
		else if (!strcmp(a, "--paper"))
			paper = 1;
		else if (!strcmp(a, "--quiet"))
			quiet = 1;
		else if (!strcmp(a, "--cells") && i + 1 < argc)
			cells = argv[++i];
		else if (!strcmp(a, "--random") && i + 1 < argc)
			nrand = atoi(argv[++i]);
		else if (!strcmp(a, "--goals") && i + 1 < argc) {
			goals = 0;
			char buf[128];
			snprintf(buf, sizeof buf, "%s", argv[++i]);
			for (char *t = strtok(buf, ","); t; t = strtok(NULL, ",")) {
				int k = 0;
				while (k < 5 && strcmp(t, goal_names[k]))
					k++;
				if (k == 5) {
					fprintf(stderr, "proportion-grid: --goals: '%s' is not wrong, pops, "
							"jitter, bones or contacts\n",
						t);
					return 2;
				}
				goals |= 1 << k;
			}
		} else if (!strcmp(a, "--bend-side") && i + 1 < argc)
			bend_side = atof(argv[++i]);
		else if (!strcmp(a, "--seed") && i + 1 < argc)
			seed = strtoull(argv[++i], NULL, 10);
		else if (!strcmp(a, "--list")) {
			body b[MAX_BODIES];
			int n = grid_bodies(b);
			for (int k = 0; k < n; k++)
				printf("%d %s\n", k, b[k].name);
			return 0;
		} else if (!strcmp(a, "-h") || !strcmp(a, "--help")) {
			fputs(usage, stdout);
			return 0;
		} else if (a[0] == '-') {
			fprintf(stderr, "proportion-grid: unknown option '%s'\n%s", a, usage);
			return 2;
		} else if (ntakes < 256) {
			takes[ntakes++] = (char *)a;
		}
	}
	if (nrand < 0 || nrand > MAX_BODIES) {
		fprintf(stderr, "proportion-grid: --random takes 0 to %d\n", MAX_BODIES);
		return 2;
	}
	if (!ntakes) {
		ntakes = list_dir(RT_BENCH_MOCAP, takes, 128);
		ntakes += list_dir(RT_BENCH_FIXTURES, takes + ntakes, 128);
	}
	if (!ntakes) {
		fprintf(stderr, "proportion-grid: no takes\n");
		return 2;
	}

	body all[MAX_BODIES];
	int nall = nrand ? random_bodies(all, nrand, seed) : grid_bodies(all);
	int use[MAX_BODIES], nuse = 0;
	if (cells) {
		const char *p = cells;
		while (*p) {
			char *e;
			long k = strtol(p, &e, 10);
			if (e == p || k < 0 || k >= nall) {
				fprintf(stderr, "proportion-grid: --cells '%s': no cell %s\n", cells, p);
				return 2;
			}
			use[nuse++] = (int)k;
			p = *e == ',' ? e + 1 : e;
			if (*e && *e != ',') {
				fprintf(stderr, "proportion-grid: --cells '%s': not a list\n", cells);
				return 2;
			}
		}
	} else {
		for (int k = 0; k < nall; k++)
			use[nuse++] = k;
	}

	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	if (paper)
		rt_retarget_opts_paper(&o);
	o.budget_ms = 0;
	if (bend_side >= 0)
		o.bend_side = bend_side;
	rt_retarget_opts ro = o;
	ro.method = RT_METHOD_ROTATIONS;

	printf("| take | body | frames | wrong-way frames edm (rot) | pops edm (rot) | jitter edm / rot "
	       "| max bone error | close-pair error edm / rot | goals |\n");
	printf("|---|---|---|---|---|---|---|---|---|\n");
	long missed = 0, ncells = 0, wrong_total = 0, pops_total = 0;
	double worst_jr = 0;
	for (int t = 0; t < ntakes; t++) {
		static rt_bvh src;
		rt_err err;
		if (rt_bvh_load(takes[t], &src, &err)) {
			fprintf(stderr, "proportion-grid: %s\n", err.msg);
			return 2;
		}
		const family *fam = family_of(&src.skel);
		if (!fam) {
			fprintf(stderr, "proportion-grid: %s: not a skeleton family this knows "
					"(CMU mb, 3dsMax, Daz, Bandai)\n",
				takes[t]);
			return 2;
		}
		const char *base = strrchr(takes[t], '/');
		base = base ? base + 1 : takes[t];
		for (int u = 0; u < nuse; u++) {
			const body *b = &all[use[u]];
			static rt_skeleton tgt;
			tgt = src.skel;
			if (apply_body(&tgt, fam, b))
				return 2;
			int map[RT_MAX_JOINTS];
			for (int j = 0; j < RT_MAX_JOINTS; j++)
				map[j] = j;
			static rt_rig rig;
			if (rt_rig_build(&rig, &src.skel, &tgt, map, &err)) {
				fprintf(stderr, "proportion-grid: %s\n", err.msg);
				return 2;
			}
			/* the legs: the two lowest leaves of the source on
			 * average over the take, as retarget does */
			{
				double pos[RT_MAX_JOINTS][3], end[RT_MAX_JOINTS][3];
				double pts[RT_MAX_POINTS][3], acc[RT_MAX_POINTS][3];
				memset(acc, 0, sizeof acc);
				int used = 0;
				for (int f = 0; f < src.nframes; f += 1 + src.nframes / 200, used++) {
					rt_skel_fk(&src.skel, src.motion + (size_t)f * (size_t)src.skel.nchannels,
						   pos, NULL, end);
					rt_rig_src_points(&rig, (const double(*)[3])pos,
							  (const double(*)[3])end, pts);
					for (int p = 0; p < rig.np; p++)
						for (int i = 0; i < 3; i++)
							acc[p][i] += pts[p][i];
				}
				for (int p = 0; p < rig.np; p++)
					for (int i = 0; i < 3; i++)
						acc[p][i] /= used;
				rt_rig_set_reference(&rig, (const double(*)[3])acc);
			}
			cell c;
			memset(&c, 0, sizeof c);
			struct timespec t0, t1;
			clock_gettime(CLOCK_MONOTONIC, &t0);
			if (measure(&rig, &src, &o, &c.e) || measure(&rig, &src, &ro, &c.r)) {
				fprintf(stderr, "proportion-grid: %s: %s: retargeting failed\n", base,
					b->name);
				return 1;
			}
			clock_gettime(CLOCK_MONOTONIC, &t1);
			c.seconds = (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
			char why[96];
			int ok = goals_met(&c, goals, why, sizeof why);
			double jr = c.r.jitter_ratio > 0 ? c.e.jitter_ratio / c.r.jitter_ratio : 1;
			worst_jr = fmax(worst_jr, jr);
			wrong_total += c.e.mirrored_frames;
			pops_total += c.e.pop_frames;
			ncells++;
			missed += !ok;
			if (!quiet || !ok)
				printf("| %s | %s | %ld | %ld (%ld) | %ld (%ld) | %.3f / %.3f = %.3f | %.1e | "
				       "%.4f / %.4f%s | %s |\n",
				       base, b->name, c.e.frames, c.e.mirrored_frames, c.r.mirrored_frames,
				       c.e.pop_frames, c.r.pop_frames, c.e.jitter_ratio, c.r.jitter_ratio, jr,
				       c.e.bone_err_max, c.e.close_mean, c.r.close_mean,
				       c.r.close_mean >= GRID_BROKEN ? " (broken)" : "", ok ? "met" : why);
			fflush(stdout);
			rt_rig_free(&rig);
		}
		rt_bvh_free(&src);
	}
	printf("\n%ld cells, %ld missed a goal; wrong-way frames %ld, pops %ld, worst jitter ratio "
	       "%.3f\n",
	       ncells, missed, wrong_total, pops_total, worst_jr);
	return check && missed ? 1 : 0;
}
