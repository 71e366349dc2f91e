/* retarget: offline retargeting of a BVH take onto another skeleton.
 *
 *   retarget SRC.bvh -o OUT.bvh|OUT.vrma [--target TGT.bvh|AVATAR.vrm [--map MAP]]
 *            [--format bvh|vrma] [--print-map]
 *            [--scale NAME=F]... [--method edm|rotations] [--iters N]
 *            [--first-iters N] [--budget-ms X] [--stats STATS.jsonl]
 *            [--distances SPEC [--units U] [--noise-mm S] [--dropout P]
 *             [--noise-model gauss|uwb]
 *             [--anchors SPEC] [--seed N]] [--report]
 *
 * Exit status: 0 success, 2 bad input (nothing written), 1 other failure.
 */
#include <errno.h>
#include <getopt.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "avatar_out.h"
#include "outfile.h"
#include "rt_bvh.h"
#include "rt_math.h"
#include "rt_metrics.h"
#include "rt_retarget.h"
#include "rt_sensor_model.h"
#include "rt_suit.h"
#include "rt_suit_eval.h"
#include "tool.h"



static const char usage_text[] =
	"Usage: retarget SRC.bvh -o OUT.bvh [options]\n"
	"\n"
	"Retarget the motion of SRC.bvh onto a target skeleton with the normalized\n"
	"Euclidean distance matrix method (Bernardin et al., MIG 2017) and write it\n"
	"as OUT.bvh (the target's joints, in its order, every source frame).\n"
	"\n"
	"Target skeleton (default: the source skeleton itself):\n"
	"  -t, --target TGT.bvh   use TGT.bvh's HIERARCHY; joints matched by name\n"
	"  -t, --target AVATAR.vrm  an avatar: VRM 0.x / 1.0, or a .glb / .gltf whose\n"
	"                         node names are humanoid (Mixamo, VRoid, Unity); the\n"
	"                         source's humanoid bones are found by name (CMU,\n"
	"                         Bandai, Mixamo, VRM/Unity families)\n"
	"  -m, --map MAP          joint-name map, one 'SOURCE TARGET' per line; for an\n"
	"                         avatar 'SOURCE BONE' (VRM bone names; SOURCE '-'\n"
	"                         drops the bone), overriding or completing the guess\n"
	"      --target-map FILE  for a plain glTF: 'NODE BONE' lines naming which\n"
	"                         nodes are which VRM bones (completing the guess)\n"
	"      --print-map        print which source joint drives which avatar bone\n"
	"                         and exit\n"
	"  -s, --scale NAME=F     multiply the length of every bone leaving joint\n"
	"                         NAME by F (NAME may be a glob: '*ForeArm=1.35');\n"
	"                         repeatable, applied in order after --target\n"
	"Method:\n"
	"      --method edm|rotations  edm (default) or the baseline: local\n"
	"                         rotation transfer\n"
	"      --iters N          solver iterations per frame (default 50)\n"
	"      --first-iters N    iterations for the first frame (default 1000)\n"
	"      --budget-ms X      per-frame wall-clock deadline, 0 = none (default 5)\n"
	"      --paper            the paper's exact solver: plain spectral gradient\n"
	"                         from the previous solution, eq. 6 weights only (no\n"
	"                         preconditioner, contact weights or temporal term)\n"
	"Sensor suit (simulated from SRC.bvh's motion, solved from distances):\n"
	"      --distances SPEC   retarget from the distances a suit would measure:\n"
	"                         'default' (17 nodes: pelvis, chest, head, shoulders,\n"
	"                         elbows, wrists, hips, knees, ankles, toes; every\n"
	"                         pair), 'A,B,...' (these joints, every pair) or\n"
	"                         '@FILE' (node names or 'A B' pairs, one a line)\n"
	"      --units U          SRC.bvh's units: m, cm, mm, in or cmu (CMU's\n"
	"                         0.056444 m); needed by --noise-mm and --anchors\n"
	"      --noise-mm S       Gaussian noise on every distance (default 0)\n"
	"      --dropout P        probability a measurement is missing (default 0)\n"
	"      --noise-model M    gauss (default: --noise-mm, independent dropouts) or\n"
	"                         uwb (UWB-like: 1-3 cm a link, a longer path when the\n"
	"                         body blocks the line of sight, burst dropouts of\n"
	"                         covered nodes; needs --units; see retarget(1))\n"
	"      --anchors SPEC     room anchors: 'default' (4, corners of a 6 m room,\n"
	"                         0.5 / 2.5 m high) or 'x,y,z;...' in metres, Y up\n"
	"      --seed N           the simulator's seed (default 1)\n"
	"      --hold-ms X        a missing pair keeps its last value this long\n"
	"                         (default 100)\n"
	"Output:\n"
	"  -o, --output OUT.bvh   the retargeted motion (required); onto an avatar the\n"
	"                         avatar's humanoid skeleton (VRM bone names, metres)\n"
	"      --format bvh|vrma  avatar output as BVH or VRM Animation (.vrma, glTF\n"
	"                         2.0 + VRMC_vrm_animation); default: by OUT's\n"
	"                         extension\n"
	"      --stats FILE       one JSON object per frame (solver figures and the\n"
	"                         solved joint positions, target joint order)\n"
	"      --report           print timing and quality, side by side with the\n"
	"                         rotation-transfer baseline; with --distances also\n"
	"                         the joint error against the pose retargeted from\n"
	"                         the true positions\n"
	"  -q, --quiet            no progress bar\n"
	"  -h, --help             this help\n"
	"  -V, --version          print the version\n"
	"\n"
	"Files are written to a temporary name and renamed: a failure never leaves\n"
	"half a file. Exit status: 0 ok, 2 bad input (nothing written), 1 failure.\n"
	"Environment: RETARGETD_ISA=scalar|avx2|avx512 caps the solver's kernels\n"
	"(default: the best this CPU has; the portable one solves to the same result).\n";

typedef struct opts {
	const char *src, *out, *target, *map, *stats, *target_map;
	const char *scales[RT_MAX_JOINTS];
	int nscales;
	int report, quiet, print_map;
	avatar_format format;
	rt_retarget_opts ro;
	const char *distances, *anchors;
	double m_per_unit, noise_mm, dropout;
	unsigned long long seed;
	rt_noise_kind noise_model;
} opts;


static int parse_args(int argc, char **argv, opts *o)
{
	enum { O_METHOD = 256, O_ITERS, O_FIRST, O_BUDGET, O_STATS, O_REPORT, O_PAPER,
	       O_DIST, O_UNITS, O_NOISE, O_DROPOUT, O_ANCHORS, O_SEED, O_HOLD,
	       O_FORMAT, O_PRINT_MAP, O_TARGET_MAP, O_NOISE_MODEL };
	static const struct option lo[] = {
		{"output", required_argument, 0, 'o'},
		{"target", required_argument, 0, 't'},
		{"map", required_argument, 0, 'm'},
		{"scale", required_argument, 0, 's'},
		{"method", required_argument, 0, O_METHOD},
		{"iters", required_argument, 0, O_ITERS},
		{"first-iters", required_argument, 0, O_FIRST},
		{"budget-ms", required_argument, 0, O_BUDGET},
		{"stats", required_argument, 0, O_STATS},
		{"report", no_argument, 0, O_REPORT},
		{"paper", no_argument, 0, O_PAPER},
		{"distances", required_argument, 0, O_DIST},
		{"units", required_argument, 0, O_UNITS},
		{"noise-mm", required_argument, 0, O_NOISE},
		{"dropout", required_argument, 0, O_DROPOUT},
		{"anchors", required_argument, 0, O_ANCHORS},
		{"seed", required_argument, 0, O_SEED},
		{"noise-model", required_argument, 0, O_NOISE_MODEL},
		{"hold-ms", required_argument, 0, O_HOLD},
		{"format", required_argument, 0, O_FORMAT},
		{"print-map", no_argument, 0, O_PRINT_MAP},
		{"target-map", required_argument, 0, O_TARGET_MAP},
		{"quiet", no_argument, 0, 'q'},
		{"help", no_argument, 0, 'h'},
		{"version", no_argument, 0, 'V'},
		{0, 0, 0, 0},
	};
	memset(o, 0, sizeof *o);
	rt_retarget_opts_default(&o->ro);
	o->seed = 1;
	int c;
	opterr = 0;
	while ((c = getopt_long(argc, argv, ":o:t:m:s:qhV", lo, NULL)) != -1) {
		switch (c) {
		case 'o': o->out = optarg; break;
		case 't': o->target = optarg; break;
		case 'm': o->map = optarg; break;
		case 's':
			if (o->nscales >= RT_MAX_JOINTS)
				return tool_bad("too many --scale options", "");
			o->scales[o->nscales++] = optarg;
			break;
		case O_METHOD:
			if (!strcmp(optarg, "edm"))
				o->ro.method = RT_METHOD_EDM;
			else if (!strcmp(optarg, "rotations"))
				o->ro.method = RT_METHOD_ROTATIONS;
			else
				return tool_bad("--method: '%s' is not edm or rotations", optarg);
			break;
		case O_ITERS:
			if (tool_parse_int(optarg, &o->ro.iters))
				return tool_bad("--iters: '%s' is not a non-negative integer", optarg);
			break;
		case O_FIRST:
			if (tool_parse_int(optarg, &o->ro.first_iters))
				return tool_bad("--first-iters: '%s' is not a non-negative integer", optarg);
			break;
		case O_BUDGET: {
			double v;
			if (tool_parse_double(optarg, &v) || v < 0)
				return tool_bad("--budget-ms: '%s' is not a non-negative number", optarg);
			o->ro.budget_ms = v;
			break;
		}
		case O_STATS: o->stats = optarg; break;
		case O_DIST: o->distances = optarg; break;
		case O_ANCHORS: o->anchors = optarg; break;
		case O_UNITS: {
			static const struct {
				const char *name;
				double m;
			} u[] = {{"m", 1}, {"cm", 0.01}, {"mm", 0.001}, {"in", 0.0254}, {"cmu", 0.056444}};
			o->m_per_unit = 0;
			for (size_t i = 0; i < sizeof u / sizeof u[0]; i++)
				if (!strcmp(optarg, u[i].name))
					o->m_per_unit = u[i].m;
			if (!o->m_per_unit)
				return tool_bad("--units: '%s' is not m, cm, mm, in or cmu", optarg);
			break;
		}
		case O_NOISE:
		case O_DROPOUT:
		case O_HOLD: {
			double v;
			if (tool_parse_double(optarg, &v) || v < 0 || (c == O_DROPOUT && v > 1))
				return tool_bad(c == O_NOISE	    ? "--noise-mm: '%s' is not a non-negative number"
					   : c == O_HOLD    ? "--hold-ms: '%s' is not a non-negative number"
							    : "--dropout: '%s' is not a probability (0 to 1)",
					   optarg);
			if (c == O_NOISE)
				o->noise_mm = v;
			else if (c == O_HOLD)
				o->ro.hold_ms = v;
			else
				o->dropout = v;
			break;
		}
		case O_SEED: {
			unsigned long long v;
			if (tool_parse_u64(optarg, 10, &v))
				return tool_bad("--seed: '%s' is not a non-negative integer", optarg);
			o->seed = v;
			break;
		}
		case O_NOISE_MODEL: {
			rt_err e;
			if (rt_noise_kind_parse(optarg, &o->noise_model, &e))
				return tool_bad("--noise-model: '%s' is not gauss or uwb", optarg);
			break;
		}
		case O_REPORT: o->report = 1; break;
		case O_PRINT_MAP: o->print_map = 1; break;
		case O_TARGET_MAP: o->target_map = optarg; break;
		case O_FORMAT:
			if (!strcmp(optarg, "bvh"))
				o->format = AVATAR_FMT_BVH;
			else if (!strcmp(optarg, "vrma"))
				o->format = AVATAR_FMT_VRMA;
			else
				return tool_bad("--format: '%s' is not bvh or vrma", optarg);
			break;
		case O_PAPER: rt_retarget_opts_paper(&o->ro); break;
		case 'q': o->quiet = 1; break;
		case 'h': tool_help(usage_text);
		case 'V': tool_version(RT_VERSION);
		default: return tool_bad_option(c, argv);
		}
	}
	if (optind >= argc)
		return tool_bad("%sno source BVH given", "");
	if (optind + 1 < argc)
		return tool_bad("unexpected argument '%s'", argv[optind + 1]);
	o->src = argv[optind];
	if (o->target_map && !(o->target && rt_is_avatar_path(o->target)))
		return tool_bad("%s--target-map needs --target MODEL.glb|.gltf", "");
	if (o->print_map && !(o->target && rt_is_avatar_path(o->target)))
		return tool_bad("%s--print-map needs --target AVATAR.vrm|.glb|.gltf", "");
	if (!o->out && !o->print_map)
		return tool_bad("%sno output given (-o OUT.bvh)", "");
	if (!o->format && o->out)
		o->format = avatar_format_of(o->out);
	if (o->format == AVATAR_FMT_VRMA && !(o->target && rt_is_avatar_path(o->target)))
		return tool_bad("%sVRM Animation output needs --target AVATAR.vrm|.glb|.gltf", "");
	if (o->target && rt_is_avatar_path(o->target) && (o->nscales || o->distances))
		return tool_bad("%s--scale and --distances do not apply to an avatar target", "");
	if (o->map && !o->target)
		return tool_bad("%s--map needs --target", "");
	if (!o->distances && (o->anchors || o->noise_mm > 0 || o->dropout > 0))
		return tool_bad("%s--anchors, --noise-mm and --dropout need --distances", "");
	if (!o->distances && o->noise_model != RT_NOISE_GAUSS)
		return tool_bad("%s--noise-model needs --distances", "");
	if (o->distances && (o->anchors || o->noise_mm > 0 || o->noise_model == RT_NOISE_UWB) &&
	    !o->m_per_unit)
		return tool_bad("%s--noise-mm, --noise-model uwb and --anchors need --units (the source's units)", "");
	if (o->noise_model == RT_NOISE_UWB && o->noise_mm > 0)
		return tool_bad("%s--noise-mm is for --noise-model gauss (uwb has its own: 1-3 cm a link)", "");
	if (o->distances && o->ro.method != RT_METHOD_EDM)
		return tool_bad("%s--distances needs --method edm", "");
	return 0;
}

/* ------------------------------------------------------------ helpers */

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return (x > y) - (x < y);
}

static double pct(const double *sorted, long n, double q)
{
	if (n <= 0)
		return 0;
	long i = (long)ceil(q * (double)n) - 1;
	if (i < 0)
		i = 0;
	if (i >= n)
		i = n - 1;
	return sorted[i];
}

static void progress(long i, long n)
{
	static int last = -1;
	int p = (int)(100 * (i + 1) / n);
	if (p == last)
		return;
	last = p;
	int w = 40, k = p * w / 100;
	fprintf(stderr, "\r[%.*s%*s] %3d%% %ld/%ld", k,
		"########################################", w - k, "", p, i + 1, n);
	if (i + 1 == n)
		fputc('\n', stderr);
}

/* Points of the target frame's FK (the pose that is written). */
static void output_points(const rt_rig *rig, const double *frame,
			  double (*pos)[3], double (*end)[3], double (*pts)[3])
{
	rt_skel_fk(&rig->tgt, frame, pos, NULL, end);
	rt_rig_tgt_points(rig, (const double(*)[3])pos, (const double(*)[3])end, pts);
}

static void write_stats_line(FILE *f, long frame, const rt_frame_stats *s,
			     const rt_rig *rig, const double (*x)[3],
			     const double *tgt_frame, double (*pos)[3])
{
	fprintf(f,
		"{\"frame\":%ld,\"solve_us\":%.3f,\"iterations\":%d,\"stress\":%.9g,"
		"\"converged\":%s,\"deadline_hit\":%s,\"flips_repaired\":%d,\"positions\":[",
		frame, s->solve_us, s->iterations, s->stress,
		s->converged ? "true" : "false", s->deadline_hit ? "true" : "false",
		s->flips_repaired);
	/* joints merged into a point sit on it; a dummy root sits where the
	 * output FK puts it */
	rt_skel_fk(&rig->tgt, tgt_frame, pos, NULL, NULL);
	for (int j = 0; j < rig->tgt.njoints; j++) {
		int p = rig->joint_pt[j];
		const double *v = p >= 0 && x ? x[p] : pos[j];
		fprintf(f, "%s[%.6f,%.6f,%.6f]", j ? "," : "", v[0], v[1], v[2]);
	}
	fputs("]}\n", f);
}

static void print_quality_row(const char *name, double a, double b, int have_b,
			      const char *fmt)
{
	char x[64], y[64];
	snprintf(x, sizeof x, fmt, a);
	snprintf(y, sizeof y, fmt, b);
	printf("  %-34s %14s %14s\n", name, x, have_b ? y : "-");
}

/* --------------------------------------------------------------- main */

int main(int argc, char **argv)
{
	tool_set_name("retarget");
	opts o;
	int rc = parse_args(argc, argv, &o);
	if (rc)
		return rc;

	/* Everything below is released at "out:", whichever way main ends
	 * (LeakSanitizer runs on every exit path of the CLI test). */
	int status = 0;
	rt_err err;
	static rt_bvh src;
	static rt_rig rig;
	static rt_retargeter rt, rtb;
	static rt_metrics mq, mb;
	rt_dist_meas *meas = NULL;
	double *out = NULL, *base = NULL, *avm = NULL, floor_shift = 0;
	rt_frame_stats *fs = NULL;
	double (*pos)[3] = NULL, (*end)[3] = NULL, (*sp)[3] = NULL, (*op)[3] = NULL;
	outfile so = {0}, ob = {0};
	if (rt_bvh_load(o.src, &src, &err)) {
		fprintf(stderr, "retarget: %s\n", err.msg);
		return EXIT_BADINPUT;
	}
	if (src.nframes < 1) {
		fprintf(stderr, "retarget: %s: no frames\n", o.src);
		status = EXIT_BADINPUT;
		goto out;
	}

	static rt_skeleton tgt;
	int map[RT_MAX_JOINTS];
	static avatar_target av;
	const int avatar = o.target && rt_is_avatar_path(o.target);
	if (avatar) {
		if (avatar_target_load(&av, &src.skel, o.src, o.target, o.map, o.target_map, &tgt, map,
				       &err))
			goto bad_input;
		if (o.print_map) {
			avatar_print_map(&av, &src.skel, stdout);
			goto out;
		}
	} else if (o.target) {
		if (rt_bvh_load_skeleton(o.target, &tgt, &err))
			goto bad_input;
		static rt_namemap nm;
		if (o.map && rt_namemap_load(o.map, &nm, &err))
			goto bad_input;
		if (rt_match_joints(&src.skel, &tgt, o.map ? &nm : NULL, o.target, map, &err) < 0)
			goto bad_input;
	} else {
		tgt = src.skel;
		for (int j = 0; j < tgt.njoints; j++)
			map[j] = j;
	}
	for (int i = 0; i < o.nscales; i++)
		if (rt_skel_scale_arg(&tgt, o.scales[i], &err) < 0)
			goto bad_input;

	if (rt_rig_build(&rig, avatar ? &av.ar.src : &src.skel, &tgt, map, &err))
		goto bad_input;

	/* Legs: the two lowest leaves of the source on average over the take. */
	{
		double (*acc)[3] = calloc((size_t)rig.np, sizeof *acc);
		double (*pos)[3] = calloc(RT_MAX_JOINTS, sizeof *pos);
		double (*end)[3] = calloc(RT_MAX_JOINTS, sizeof *end);
		double (*pts)[3] = calloc((size_t)rig.np, sizeof *pts);
		if (!acc || !pos || !end || !pts) {
			fprintf(stderr, "retarget: out of memory\n");
			free(acc);
			free(pos);
			free(end);
			free(pts);
			status = 1;
			goto out;
		}
		int used = 0;
		for (int f = 0; f < src.nframes; f += 1 + src.nframes / 200, used++) {
			rt_skel_fk(&rig.src, src.motion + (size_t)f * src.skel.nchannels,
				   pos, NULL, end);
			rt_rig_src_points(&rig, (const double(*)[3])pos, (const double(*)[3])end, pts);
			for (int p = 0; p < rig.np; p++)
				rt_v3add(acc[p], acc[p], pts[p]);
		}
		for (int p = 0; p < rig.np; p++)
			rt_v3scale(acc[p], acc[p], 1.0 / used);
		rt_rig_set_reference(&rig, (const double(*)[3])acc);
		if (avatar)
			rig.leg_ratio = av.ar.leg_ratio;
		free(acc);
		free(pos);
		free(end);
		free(pts);
	}

	static rt_suit suit;
	if (o.distances) {
		if (rt_suit_layout(&suit, &src.skel, o.distances, &err) ||
		    (o.anchors && rt_suit_anchors(&suit, o.anchors, 1 / o.m_per_unit, &err)))
			goto bad_input;
	}
	const double sigma = o.distances && o.noise_mm > 0 ? o.noise_mm * 1e-3 / o.m_per_unit : 0;
	static rt_sensor sensor;
	rt_noise_spec nspec = {o.noise_model, sigma, o.dropout, o.m_per_unit ? 1 / o.m_per_unit : 1,
			       src.frame_time > 0 ? src.frame_time : 1.0 / 120, o.seed};
	if (o.distances && rt_sensor_init(&sensor, &suit, &src.skel, &nspec, &err))
		goto bad_input;
	meas = o.distances ? calloc(RT_SUIT_MAX_MEAS, sizeof *meas) : NULL;

	const int nf = src.nframes, nsc = src.skel.nchannels, ntc = tgt.nchannels;
	out = calloc((size_t)nf * (size_t)ntc, sizeof(double));
	base = o.report && o.ro.method == RT_METHOD_EDM
			       ? calloc((size_t)ntc, sizeof(double))
			       : NULL;
	fs = calloc((size_t)nf, sizeof *fs);
	pos = calloc(RT_MAX_JOINTS, sizeof *pos);
	end = calloc(RT_MAX_JOINTS, sizeof *end);
	sp = calloc((size_t)rig.np, sizeof *sp);
	op = calloc((size_t)rig.np, sizeof *op);
	if (!out || !fs || !pos || !end || !sp || !op || (o.report && o.ro.method == RT_METHOD_EDM && !base) ||
	    (o.distances && !meas)) {
		fprintf(stderr, "retarget: out of memory\n");
		status = 1;
		goto out;
	}

	if (rt_retargeter_init(&rt, &rig, &o.ro, &err) ||
	    (o.distances && (rt_retargeter_set_anchors(&rt, suit.nanchors,
						       (const double(*)[3])suit.anchor, &err) ||
			     rt_retargeter_set_frame_time(&rt, src.frame_time, &err))))
		goto bad_input;
	rt_retarget_opts bo = o.ro;
	bo.method = RT_METHOD_ROTATIONS;
	if (base && rt_retargeter_init(&rtb, &rig, &bo, &err))
		goto bad_input;

	if (o.report) {
		if (rt_metrics_init(&mq, &rig, &err) || (base && rt_metrics_init(&mb, &rig, &err))) {
			fprintf(stderr, "retarget: %s\n", err.msg);
			status = 1;
			goto out;
		}
	}

	if (o.stats && outfile_open(&so, "retarget", o.stats)) {
		status = 1;
		goto out;
	}

	int show = !o.quiet && isatty(STDERR_FILENO) && nf >= 200;
	double solved_bone_max = 0, solved_bone_sum = 0;
	long solved_bone_n = 0;
	for (long f = 0; f < nf; f++) {
		const double *sf = src.motion + (size_t)f * (size_t)nsc;
		double *tf = out + (size_t)f * (size_t)ntc;
		if (o.distances) {
			rt_skel_fk(&src.skel, sf, pos, NULL, NULL);
			int n = rt_sensor_measure(&sensor, &suit, (const double(*)[3])pos, meas,
						  RT_SUIT_MAX_MEAS);
			int64_t t = (int64_t)((double)f * src.frame_time * 1e9);
			if (rt_retarget_distances(&rt, meas, n, t, tf, &fs[f], &err)) {
				fprintf(stderr, "retarget: %s: frame %ld: %s\n", o.src, f, err.msg);
				status = EXIT_BADINPUT;
				goto out;
			}
		} else if (rt_retarget_frame(&rt, sf, tf, &fs[f])) {
			fprintf(stderr, "retarget: %s: frame %ld: not finite\n", o.src, f);
			status = EXIT_BADINPUT;
			goto out;
		}
		if (so.f)
			write_stats_line(so.f, f, &fs[f], &rig,
					 o.ro.method == RT_METHOD_EDM ? (const double(*)[3])rt.x : NULL,
					 tf, pos);
		if (o.report && o.ro.method == RT_METHOD_EDM) {
			/* bones in the solver's own positions, before FK */
			for (int p = 0; p < rig.np; p++) {
				int q = rig.pt_parent[p];
				if (q < 0 || rig.pt_len_tgt[p] <= 0)
					continue;
				double e = fabs(rt_v3dist(rt.x[p], rt.x[q]) - rig.pt_len_tgt[p]) /
					   rig.pt_len_tgt[p];
				solved_bone_max = fmax(solved_bone_max, e);
				solved_bone_sum += e;
				solved_bone_n++;
			}
		}
		if (o.report) {
			rt_skel_fk(&rig.src, sf, pos, NULL, end);
			rt_rig_src_points(&rig, (const double(*)[3])pos, (const double(*)[3])end, sp);
			output_points(&rig, tf, pos, end, op);
			rt_metrics_add(&mq, (const double(*)[3])sp, (const double(*)[3])op);
			if (base) {
				rt_retarget_frame(&rtb, sf, base, NULL);
				output_points(&rig, base, pos, end, op);
				rt_metrics_add(&mb, (const double(*)[3])sp, (const double(*)[3])op);
			}
		}
		if (show)
			progress(f, nf);
	}

	if (avatar) {
		avm = avatar_motion(&av, out, nf);
		if (!avm) {
			fprintf(stderr, "retarget: out of memory\n");
			status = 1;
			goto out;
		}
		floor_shift = avatar_floor(&av, &src.skel, src.motion, avm, nf);
	} else if (rt_bvh_write_check(&tgt, out, nf, src.frame_time, &err)) {
		/* what the reader would refuse is never written: name it, as
		 * bad input (it came from the source, the target or the options) */
		fprintf(stderr, "retarget: %s: cannot write the result of %s: %s\n", o.out, o.src,
			err.msg);
		status = EXIT_BADINPUT;
		goto out;
	}
	if (outfile_open(&ob, "retarget", o.out)) {
		status = 1;
		goto out;
	}
	if ((rc = avatar ? (o.format == AVATAR_FMT_VRMA
				    ? avatar_write_vrma(&av, ob.f, avm, nf, src.frame_time)
				    : avatar_write_bvh(&av, ob.f, avm, nf, src.frame_time))
			 : rt_bvh_write(ob.f, &tgt, out, nf, src.frame_time))) {
		fprintf(stderr, "retarget: %s: write failed: %s\n", o.out,
			rc == RT_ERR_NOMEM ? "out of memory" : strerror(errno));
		status = 1;
		goto out;
	}
	if (so.f && outfile_commit(&so)) {
		status = 1;
		goto out;
	}
	if (outfile_commit(&ob)) {
		status = 1;
		goto out;
	}

	if (o.report) {
		double *t = malloc(sizeof(double) * (size_t)nf);
		if (!t) {
			fprintf(stderr, "retarget: out of memory\n");
			status = 1;
			goto out;
		}
		double iters = 0, stress = 0;
		long dl = 0, flips = 0;
		for (long f = 0; f < nf; f++) {
			t[f] = o.ro.method == RT_METHOD_EDM ? fs[f].solve_us : fs[f].frame_us;
			iters += fs[f].iterations;
			stress += fs[f].stress;
			dl += fs[f].deadline_hit;
			flips += fs[f].flips_repaired;
		}
		double first = t[0];
		/* steady state: frames after the first */
		qsort(t + 1, (size_t)(nf - 1), sizeof(double), cmp_double);
		long ns = nf - 1;
		printf("retarget report: %s -> %s (%s)\n", o.src, o.out,
		       o.ro.method == RT_METHOD_EDM ? "edm" : "rotations");
		printf("  frames                             %d (%d joints, %d points, %d pairs)\n",
		       nf, tgt.njoints, rig.np, rig.npairs);
		if (o.ro.method == RT_METHOD_EDM)
			printf("  solver                             %s, %s kernels\n",
			       o.ro.precondition ? "fast (preconditioned L-BFGS)"
						 : "paper (spectral gradient)",
			       rt_solver_isa_name((rt_solver_isa)rt.solver.isa));
		printf("  solve time per frame (us)          p50 %.1f  p99 %.1f  max %.1f\n",
		       pct(t + 1, ns, 0.5), pct(t + 1, ns, 0.99), ns > 0 ? t[nf - 1] : 0.0);
		printf("  first frame (us)                   %.1f\n", first);
		printf("  mean iterations                    %.2f\n", iters / nf);
		printf("  mean stress                        %.6g\n", stress / nf);
		printf("  deadline hits                      %ld\n", dl);
		printf("  flips repaired                     %ld\n", flips);
		if (solved_bone_n)
			printf("  solver bone-length error           mean %.2e  max %.2e (before FK)\n",
			       solved_bone_sum / solved_bone_n, solved_bone_max);
		rt_quality q, b;
		rt_metrics_result(&mq, &q);
		if (base)
			rt_metrics_result(&mb, &b);
		else
			memset(&b, 0, sizeof b);
		printf("  quality                            %14s %14s\n",
		       o.ro.method == RT_METHOD_EDM ? "edm" : "rotations",
		       base ? "rotations" : "");
		print_quality_row("close-pair error mean", q.close_mean, b.close_mean, !!base, "%.5f");
		print_quality_row("close-pair error p95", q.close_p95, b.close_p95, !!base, "%.5f");
		print_quality_row("all-pair error (omega) mean", q.all_mean, b.all_mean, !!base, "%.5f");
		print_quality_row("all-pair error (omega) p95", q.all_p95, b.all_p95, !!base, "%.5f");
		print_quality_row("max bone-length error", q.bone_err_max, b.bone_err_max, !!base, "%.2e");
		print_quality_row("jitter ratio (out / source)", q.jitter_ratio, b.jitter_ratio, !!base, "%.4f");
		print_quality_row("mirrored-limb frames", (double)q.mirrored_frames,
				  (double)b.mirrored_frames, !!base, "%.0f");
		print_quality_row("pops (accel > 20x source's)", (double)q.pop_frames,
				  (double)b.pop_frames, !!base, "%.0f");
		printf("  close-pair samples                 %ld (pairs >= 2 bones apart, source d/tau < 0.1)\n",
		       q.close_samples);
		if (avatar) {
			avatar_quality aq;
			avatar_measure(&av, &src.skel, src.motion, avm, nf, &aq);
			printf("  avatar %-27s %s, %d bones\n", "", o.target, av.a.skel.njoints);
			printf("  avatar bone-length error (m)       max %.2e\n", aq.bone_err_max);
			printf("  avatar floor shift (m)             %+.4f\n", floor_shift);
			printf("  avatar mirrored elbows/knees       %ld frames\n", aq.mirrored_frames);
			printf("  avatar feet when the source's are on the floor: %ld frames, height mean %+.4f m, worst %+.4f m\n",
			       aq.foot_frames, aq.foot_mean, aq.foot_max);
		}
		if (o.distances) {
			/* the same suit, noise and seed, side by side with the
			 * position input */
			rt_suit_eval ev;
			if (rt_suit_evaluate_model(&rig, &o.ro, &suit, src.motion, nf, src.frame_time,
						   &nspec, o.m_per_unit ? o.m_per_unit : 1, &ev, &err)) {
				fprintf(stderr, "retarget: %s\n", err.msg);
				free(t);
				status = 1;
				goto out;
			}
			const char *u = o.m_per_unit ? "m" : "units";
			if (o.noise_model == RT_NOISE_UWB)
				printf("  distance input                     %d nodes, %d pairs, %d anchors; noise uwb (%.1f%% of links blocked), dropout %.2f\n",
				       suit.nnodes, suit.npairs, suit.nanchors, 100 * ev.blocked, o.dropout);
			else
				printf("  distance input                     %d nodes, %d pairs, %d anchors; noise %.1f mm, dropout %.2f\n",
				       suit.nnodes, suit.npairs, suit.nanchors, o.noise_mm, o.dropout);
			printf("  live measured pairs per frame      %.1f\n", ev.pairs_mean);
			printf("  joint error vs position input      mean %.4f %s  p95 %.4f %s (after a rigid fit)\n",
			       ev.aligned_mean, u, ev.aligned_p95, u);
			printf("  joint error vs position input      mean %.4f %s  p95 %.4f %s (no fit%s)\n",
			       ev.unaligned_mean, u, ev.unaligned_p95, u,
			       suit.nanchors ? ", placed by the anchors" : ": body frame");
			printf("  mirror images caught               %ld\n", ev.flips);
			printf("  vs position input (rigid fit)      jitter ratio %.3f  mirrored-limb frames %ld  lag %.2f frames\n",
			       ev.jitter_ratio, ev.mirrored_frames, ev.latency_frames);
			printf("  CPU per frame, side by side (us)   distances p50 %.1f p99 %.1f first %.1f; positions p50 %.1f p99 %.1f first %.1f; p50 ratio %.2f\n",
			       ev.dist_us[0], ev.dist_us[1], ev.dist_us[2], ev.pos_us[0], ev.pos_us[1],
			       ev.pos_us[2], ev.pos_us[0] > 0 ? ev.dist_us[0] / ev.pos_us[0] : 0.0);
		}
		free(t);
	}
out:
	outfile_abort(&so); /* no-op once committed */
	outfile_abort(&ob);
	rt_metrics_free(&mq);
	rt_metrics_free(&mb);
	rt_retargeter_free(&rtb);
	rt_retargeter_free(&rt);
	rt_rig_free(&rig);
	rt_bvh_free(&src);
	free(out);
	free(base);
	free(fs);
	free(pos);
	free(end);
	free(sp);
	free(op);
	free(meas);
	free(avm);
	return status;

bad_input:
	fprintf(stderr, "retarget: %s\n", err.msg);
	status = EXIT_BADINPUT;
	goto out;
}
