/* retarget-send: replay a BVH take as a live joint-position stream, or as
 * the distances a sensor suit worn by the performer would measure.
 *
 *   retarget-send FILE.bvh [--to HOST:PORT] [--stream NAME]
 *                 [--rate realtime|max|HZ] [--loop] [--count N] [--units U]
 *                 [--distances SPEC [--noise-mm S] [--dropout P]
 *                  [--noise-model gauss|uwb] [--anchors SPEC] [--seed N]]
 *
 * Every BVH frame goes through forward kinematics and is sent as one
 * Frame of global joint positions (libretarget-client splits it when it
 * must). End Sites with a non-zero offset are sent as extra leaf joints
 * named "<joint>_end" (proto/PROTOCOL.md "End Sites"). Frames are paced on
 * absolute CLOCK_MONOTONIC deadlines, so the rate does not drift.
 *
 * --distances simulates a suit (rt_suit.h): the layout's pairs of body
 * nodes measured from the same forward kinematics, with Gaussian noise and
 * random dropouts, and with --anchors the ranges from every node to room
 * anchors whose positions go into the announcement (PROTOCOL.md "Distance
 * streams"). The announcement is the same as for positions, so the daemon
 * retargets onto the same target either way.
 *
 * Exit status: 0 done (or stopped by SIGINT / SIGTERM), 2 bad input,
 * 1 other failure.
 */
#include <errno.h>
#include <getopt.h>
#include <limits.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "rt_bvh.h"
#include "rt_sensor_model.h"
#include "rt_suit.h"
#include "rtc.h"
#include "tool.h"
#include "vmc_send.h"

#define STATUS_EVERY_NS 250000000LL
#define RESYNC_NS 500000000LL /* further behind than this: restart the clock */

static const char usage_text[] =
	"Usage: retarget-send FILE.bvh [options]\n"
	"\n"
	"Replay a BVH take to retargetd as a live stream: forward kinematics of\n"
	"every frame, sent as global joint positions. End Sites with a non-zero\n"
	"offset are sent as extra leaf joints named '<joint>_end'.\n"
	"\n"
	"  -t, --to HOST:PORT      the daemon (default 127.0.0.1:7650)\n"
	"  -s, --stream NAME       stream name (default: the file name without .bvh)\n"
	"  -r, --rate R            realtime: the file's frame rate (default); max: as\n"
	"                          fast as possible; or frames per second (120)\n"
	"  -l, --loop              start the take again at its end (one session, the\n"
	"                          sequence goes on)\n"
	"  -n, --count N           stop after N frames (default: the take once, or\n"
	"                          forever with --loop)\n"
	"  -u, --units U           units of the file: auto (default: inferred from the\n"
	"                          skeleton's height, cm if unclear), m, cm, mm, in, or\n"
	"                          cmu (CMU files: 1 unit = 0.056444 m)\n"
	"      --up y|z            the file's up axis (default y)\n"
	"      --no-ends           do not send End Sites\n"
	"      --announce-every S  re-announce every S seconds (default 2, 0: only\n"
	"                          when the daemon asks)\n"
	"      --vmc HOST:PORT     be a VMC Performer instead: send the take to a VMC\n"
	"                          Marionette (VSeeFace, Warudo, retargetd --vmc-in;\n"
	"                          their port is usually 39539) as OSC bundles of its\n"
	"                          humanoid bones (the skeleton's rest taken as the\n"
	"                          T-pose; proto/VMC.md)\n"
	"Distances (a simulated sensor suit instead of positions):\n"
	"      --distances SPEC    send the distances a suit would measure: SPEC is\n"
	"                          default (17 nodes: pelvis, chest, head, shoulders,\n"
	"                          elbows, wrists, hips, knees, ankles, toes; every\n"
	"                          pair), A,B,C,... (these joints, every pair) or\n"
	"                          @FILE (one joint, or one 'A B' pair, per line)\n"
	"      --noise-mm S        Gaussian noise on every distance, S mm standard\n"
	"                          deviation (converted with --units; default 0)\n"
	"      --dropout P         each measurement missing with probability P (0..1,\n"
	"                          default 0)\n"
	"      --noise-model M     gauss (default: --noise-mm, independent dropouts)\n"
	"                          or uwb (UWB-like: 1-3 cm noise per link, a longer\n"
	"                          path when the body blocks the line of sight,\n"
	"                          burst dropouts of covered nodes; see retarget-send(1))\n"
	"      --anchors SPEC      room anchors, announced, and their ranges to every\n"
	"                          node measured: default (4 at the corners of a\n"
	"                          6 m x 6 m room, 0.5 m and 2.5 m high) or\n"
	"                          'x,y,z;x,y,z;...' in metres, Y up\n"
	"      --seed N            seed of the noise and dropouts (default 1)\n"
	"  -q, --quiet             no status line or summary\n"
	"  -h, --help              this help\n"
	"  -V, --version           print the version\n"
	"\n"
	"Exit status: 0 done or stopped by SIGINT/SIGTERM, 2 bad input, 1 failure.\n";

typedef struct opts {
	const char *file, *stream;
	char host[256];
	int port;
	double rate; /* frames per second; 0: realtime; < 0: max */
	int loop, quiet, no_ends, units_auto;
	long count;
	rtc_units units;
	rtc_up up;
	double announce_every;
	const char *distances, *anchors; /* suit layout and anchors, or NULL */
	const char *vmc;                 /* --vmc HOST:PORT, or NULL */
	double noise_mm, dropout;
	uint64_t seed;
	rt_noise_kind noise_model;
} opts;


static int parse_args(int argc, char **argv, opts *o)
{
	enum { O_UP = 256, O_NOENDS, O_ANNOUNCE, O_DIST, O_NOISE, O_DROPOUT, O_ANCHORS, O_SEED,
	       O_NOISE_MODEL, O_VMC };
	static const struct option lo[] = {
		{"to", required_argument, 0, 't'},
		{"stream", required_argument, 0, 's'},
		{"rate", required_argument, 0, 'r'},
		{"loop", no_argument, 0, 'l'},
		{"count", required_argument, 0, 'n'},
		{"units", required_argument, 0, 'u'},
		{"up", required_argument, 0, O_UP},
		{"no-ends", no_argument, 0, O_NOENDS},
		{"announce-every", required_argument, 0, O_ANNOUNCE},
		{"distances", required_argument, 0, O_DIST},
		{"noise-mm", required_argument, 0, O_NOISE},
		{"dropout", required_argument, 0, O_DROPOUT},
		{"anchors", required_argument, 0, O_ANCHORS},
		{"seed", required_argument, 0, O_SEED},
		{"noise-model", required_argument, 0, O_NOISE_MODEL},
		{"vmc", required_argument, 0, O_VMC},
		{"quiet", no_argument, 0, 'q'},
		{"help", no_argument, 0, 'h'},
		{"version", no_argument, 0, 'V'},
		{0, 0, 0, 0},
	};
	rtc_err err;
	int c;

	memset(o, 0, sizeof *o);
	snprintf(o->host, sizeof o->host, "%s", RTC_DEFAULT_HOST);
	o->port = RTC_DEFAULT_PORT;
	o->units_auto = 1;
	o->count = -1;
	o->announce_every = 2;
	o->seed = 1;
	opterr = 0;
	int suit_opts = 0;
	while ((c = getopt_long(argc, argv, ":t:s:r:ln:u:qhV", lo, NULL)) != -1) {
		switch (c) {
		case 't':
			if (rtc_parse_hostport(optarg, o->host, sizeof o->host, &o->port, &err))
				return tool_bad("--to: %s", err.msg);
			break;
		case 's': o->stream = optarg; break;
		case 'r':
			if (!strcmp(optarg, "realtime"))
				o->rate = 0;
			else if (!strcmp(optarg, "max"))
				o->rate = -1;
			else if (tool_parse_double(optarg, &o->rate) || o->rate <= 0 || o->rate > 1e6)
				return tool_bad("--rate: '%s' is not realtime, max or a rate in Hz "
					   "(0 < HZ <= 1000000)",
					   optarg);
			break;
		case 'l': o->loop = 1; break;
		case 'n': {
			long v;
			if (tool_parse_long(optarg, 1, &v))
				return tool_bad("--count: '%s' is not a positive integer", optarg);
			o->count = v;
			break;
		}
		case 'u':
			if (!strcmp(optarg, "auto"))
				o->units_auto = 1;
			else if (rtc_units_parse(optarg, &o->units))
				return tool_bad("--units: '%s' is not auto, m, cm, mm, in or cmu", optarg);
			else
				o->units_auto = 0;
			break;
		case O_UP:
			if (!strcmp(optarg, "y") || !strcmp(optarg, "Y"))
				o->up = RTC_UP_Y;
			else if (!strcmp(optarg, "z") || !strcmp(optarg, "Z"))
				o->up = RTC_UP_Z;
			else
				return tool_bad("--up: '%s' is not y or z", optarg);
			break;
		case O_NOENDS: o->no_ends = 1; break;
		case O_ANNOUNCE:
			if (tool_parse_double(optarg, &o->announce_every) || o->announce_every < 0)
				return tool_bad("--announce-every: '%s' is not a number of seconds >= 0",
					   optarg);
			break;
		case O_DIST: o->distances = optarg; break;
		case O_NOISE:
			if (tool_parse_double(optarg, &o->noise_mm) || o->noise_mm < 0 ||
			    o->noise_mm > 1e6)
				return tool_bad("--noise-mm: '%s' is not a number of millimetres >= 0",
					   optarg);
			suit_opts = 1;
			break;
		case O_DROPOUT:
			if (tool_parse_double(optarg, &o->dropout) || o->dropout < 0 || o->dropout > 1)
				return tool_bad("--dropout: '%s' is not a probability in 0..1", optarg);
			suit_opts = 1;
			break;
		case O_ANCHORS:
			o->anchors = optarg;
			suit_opts = 1;
			break;
		case O_SEED: {
			unsigned long long v;
			if (tool_parse_u64(optarg, 0, &v))
				return tool_bad("--seed: '%s' is not a non-negative integer", optarg);
			o->seed = v;
			suit_opts = 1;
			break;
		}
		case O_NOISE_MODEL: {
			rt_err e;
			if (rt_noise_kind_parse(optarg, &o->noise_model, &e))
				return tool_bad("--noise-model: '%s' is not gauss or uwb", optarg);
			suit_opts = 1;
			break;
		}
		case O_VMC: {
			char h[256];
			int pt;
			if (rtc_parse_hostport(optarg, h, sizeof h, &pt, &err))
				return tool_bad("--vmc: %s", err.msg);
			o->vmc = optarg;
			break;
		}
		case 'q': o->quiet = 1; break;
		case 'h': tool_help(usage_text);
		case 'V': tool_version(RT_VERSION);
		default: return tool_bad_option(c, argv);
		}
	}
	if (o->vmc && (o->distances || o->up == RTC_UP_Z))
		return tool_bad("--vmc: not with %s (VMC sends a Y-up humanoid's rotations)",
				o->distances ? "--distances" : "--up z");
	if (suit_opts && !o->distances)
		return tool_bad("%s--noise-mm, --dropout, --noise-model, --anchors and --seed need --distances", "");
	if (o->noise_model == RT_NOISE_UWB && o->noise_mm > 0)
		return tool_bad("%s--noise-mm is for --noise-model gauss (uwb has its own: 1-3 cm a link)", "");
	if (optind >= argc)
		return tool_bad("%sno BVH file given", "");
	if (optind + 1 < argc)
		return tool_bad("unexpected argument '%s'", argv[optind + 1]);
	o->file = argv[optind];
	return 0;
}

/* The file name without directory and .bvh, made a valid stream name. */
static void default_stream(const char *path, char *out, size_t cap)
{
	const char *b = strrchr(path, '/');
	size_t n;

	b = b ? b + 1 : path;
	n = strlen(b);
	if (n > 4 && !strcasecmp(b + n - 4, ".bvh"))
		n -= 4;
	if (n > RTC_MAX_NAME)
		n = RTC_MAX_NAME;
	if (n >= cap)
		n = cap - 1;
	for (size_t i = 0; i < n; i++) {
		unsigned char ch = (unsigned char)b[i];
		out[i] = ch < 0x20 || ch == 0x7f ? '_' : (char)ch;
	}
	out[n] = 0;
	if (!n)
		snprintf(out, cap, "bvh");
}

/* Units from the rest pose's extent: the unit that makes the figure closest
 * to 1.75 m, if that is a plausible human size (0.5 .. 3 m); else cm. */
static rtc_units infer_units(const rt_skeleton *s, double *extent, int *plausible)
{
	static const rtc_units cand[] = {RTC_UNITS_METRES, RTC_UNITS_CENTIMETRES,
					 RTC_UNITS_MILLIMETRES, RTC_UNITS_INCHES, RTC_UNITS_CMU};
	double pos[RT_MAX_JOINTS][3], end[RT_MAX_JOINTS][3], lo[3], hi[3];
	rtc_units best = RTC_UNITS_CENTIMETRES;
	double bestd = INFINITY;

	rt_skel_fk(s, NULL, pos, NULL, end);
	for (int k = 0; k < 3; k++) {
		lo[k] = INFINITY;
		hi[k] = -INFINITY;
	}
	for (int j = 0; j < s->njoints; j++)
		for (int k = 0; k < 3; k++) {
			lo[k] = fmin(lo[k], fmin(pos[j][k], end[j][k]));
			hi[k] = fmax(hi[k], fmax(pos[j][k], end[j][k]));
		}
	*extent = 0;
	for (int k = 0; k < 3; k++)
		*extent = fmax(*extent, hi[k] - lo[k]);
	for (size_t i = 0; i < sizeof cand / sizeof cand[0]; i++) {
		double m = *extent * rtc_units_metres(cand[i]);
		double d = m > 0 ? fabs(log(m / 1.75)) : INFINITY;
		if (d < bestd) {
			bestd = d;
			best = cand[i];
		}
	}
	*plausible = bestd <= log(3.0 / 1.75) && *extent * rtc_units_metres(best) >= 0.5;
	return *plausible ? best : RTC_UNITS_CENTIMETRES;
}

static double rate_of(long frames, double secs)
{
	return secs > 0 ? (double)frames / secs : 0;
}

/* --vmc: the take as a VMC Performer, paced as the stream would be. */
static int run_vmc(const opts *o, const rt_bvh *bvh)
{
	const rt_skeleton *sk = &bvh->skel;
	char h[256], port[16], err[RT_ERR_LEN];
	int pt;
	rtc_err e;
	if (rtc_parse_hostport(o->vmc, h, sizeof h, &pt, &e))
		return tool_bad("--vmc: %s", e.msg);
	snprintf(port, sizeof port, "%d", pt);
	static vmc_perf vp;
	if (vmc_perf_open(&vp, sk, rtc_units_metres(o->units), h, port, o->file, err, sizeof err)) {
		fprintf(stderr, "retarget-send: %s\n", err);
		return EXIT_BADINPUT;
	}
	double period = o->rate > 0 ? 1.0 / o->rate : o->rate == 0 ? bvh->frame_time : 0;
	long total = o->count > 0 ? o->count : o->loop ? LONG_MAX : bvh->nframes;
	if (!o->loop && total > bvh->nframes)
		total = bvh->nframes;
	if (!o->quiet)
		fprintf(stderr,
			"retarget-send: %s: %d humanoid bones of %d joints, units %s, facing %s; VMC "
			"Performer -> %s:%s\n",
			o->file, vp.nbones, sk->njoints, rtc_units_name(o->units),
			vp.mirror_x ? "+Z" : "-Z", h[0] ? h : "127.0.0.1", port);
	tool_catch_stop();
	int64_t period_ns = (int64_t)llround(period * 1e9);
	int64_t t0 = rtc_now_ns(), start = t0;
	long sent = 0, f = 0;
	int status = 0;
	while (sent < total && !tool_stop) {
		if (period_ns > 0) {
			int64_t due = t0 + (int64_t)sent * period_ns;
			int64_t now = rtc_now_ns();
			if (now - due > RESYNC_NS) {
				t0 = now - (int64_t)sent * period_ns;
				due = now;
			}
			struct timespec ts = {(time_t)(due / 1000000000LL), (long)(due % 1000000000LL)};
			while (!tool_stop &&
			       clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR)
				;
			if (tool_stop)
				break;
		}
		const double *frame = bvh->motion + (size_t)f * (size_t)sk->nchannels;
		if (vmc_perf_send(&vp, frame, (double)(rtc_now_ns() - start) * 1e-9, err,
				  sizeof err)) {
			fprintf(stderr, "retarget-send: %s: frame %ld: %s\n", o->file, f, err);
			status = 1;
			break;
		}
		sent++;
		if (++f >= bvh->nframes)
			f = 0;
	}
	if (!o->quiet) {
		double secs = (rtc_now_ns() - start) / 1e9;
		fprintf(stderr, "retarget-send: %s%ld VMC bundles in %.2f s (%.1f/s)\n",
			tool_stop ? "stopped: " : "", sent, secs, rate_of(sent, secs));
	}
	vmc_perf_close(&vp);
	return status;
}

int main(int argc, char **argv)
{
	tool_set_name("retarget-send");
	opts o;
	int rc = parse_args(argc, argv, &o);
	if (rc)
		return rc;

	static rt_bvh bvh;
	rt_err rerr;
	if (rt_bvh_load(o.file, &bvh, &rerr)) {
		fprintf(stderr, "retarget-send: %s\n", rerr.msg);
		return EXIT_BADINPUT;
	}
	const rt_skeleton *sk = &bvh.skel;
	if (bvh.nframes < 1) {
		fprintf(stderr, "retarget-send: %s: no frames\n", o.file);
		return EXIT_BADINPUT;
	}
	if (o.rate == 0 && !(bvh.frame_time > 0)) {
		fprintf(stderr, "retarget-send: %s: Frame Time is %g: give --rate HZ or max\n",
			o.file, bvh.frame_time);
		return EXIT_BADINPUT;
	}

	/* The stream's joints: the BVH's, then its End Sites. */
	static char names[RTC_MAX_JOINTS][RTC_MAX_NAME + 1];
	static const char *namep[RTC_MAX_JOINTS];
	static int parents[RTC_MAX_JOINTS], src_of[RTC_MAX_JOINTS];
	static float offsets[RTC_MAX_JOINTS][3];
	static char orders[RTC_MAX_JOINTS][4];
	static const char *orderp[RTC_MAX_JOINTS];
	static unsigned char haspos[RTC_MAX_JOINTS];
	int n = 0, nends = 0;
	for (int j = 0; j < sk->njoints; j++, n++) {
		const rt_joint *jt = &sk->joints[j];
		if (strlen(jt->name) > RTC_MAX_NAME) {
			fprintf(stderr, "retarget-send: %s: joint '%s': name longer than %d bytes\n",
				o.file, jt->name, RTC_MAX_NAME);
			return EXIT_BADINPUT;
		}
		snprintf(names[n], sizeof names[n], "%s", jt->name);
		parents[n] = jt->parent;
		src_of[n] = j;
		for (int k = 0; k < 3; k++)
			offsets[n][k] = (float)jt->offset[k];
		int no = 0;
		for (int c = 0; c < jt->nchan; c++)
			if (jt->chan[c] >= RT_CH_XROT && no < 3)
				orders[n][no++] = (char)('X' + (jt->chan[c] - RT_CH_XROT));
		orders[n][no] = 0;
		haspos[n] = (unsigned char)rt_joint_has_pos(jt);
	}
	for (int j = 0; !o.no_ends && j < sk->njoints; j++) {
		const rt_joint *jt = &sk->joints[j];
		if (!jt->has_end || (jt->end_offset[0] == 0 && jt->end_offset[1] == 0 &&
				     jt->end_offset[2] == 0))
			continue;
		if (n >= RTC_MAX_JOINTS) {
			int total = n;
			for (int k = j; k < sk->njoints; k++)
				total += sk->joints[k].has_end;
			fprintf(stderr,
				"retarget-send: %s: %d joints and their End Sites make more than %d "
				"stream joints (%d); use --no-ends\n",
				o.file, sk->njoints, RTC_MAX_JOINTS, total);
			return EXIT_BADINPUT;
		}
		if (strlen(jt->name) + 4 > RTC_MAX_NAME) {
			fprintf(stderr,
				"retarget-send: %s: joint '%s': its End Site name '%s_end' is longer "
				"than %d bytes; use --no-ends\n",
				o.file, jt->name, jt->name, RTC_MAX_NAME);
			return EXIT_BADINPUT;
		}
		snprintf(names[n], sizeof names[n], "%s_end", jt->name);
		if (rt_skel_find(sk, names[n]) >= 0) {
			fprintf(stderr,
				"retarget-send: %s: joint '%s' has an End Site, and a joint is already "
				"named '%s'; use --no-ends\n",
				o.file, jt->name, names[n]);
			return EXIT_BADINPUT;
		}
		parents[n] = j;
		src_of[n] = -1 - j;
		for (int k = 0; k < 3; k++)
			offsets[n][k] = (float)jt->end_offset[k];
		orders[n][0] = 0;
		haspos[n] = 0;
		n++;
		nends++;
	}
	for (int j = 0; j < n; j++) {
		namep[j] = names[j];
		orderp[j] = orders[j];
	}

	double extent = 0;
	int plausible = 1;
	if (o.units_auto)
		o.units = infer_units(sk, &extent, &plausible);
	if (o.vmc) {
		rc = run_vmc(&o, &bvh);
		rt_bvh_free(&bvh);
		return rc;
	}

	/* --distances: the suit on the file's skeleton (its joints are the
	 * first announced joints, so a node's joint index is its node id) */
	static rt_suit suit;
	static rt_sensor sensor;
	static rt_dist_meas meas[RT_SUIT_MAX_MEAS];
	static rtc_distance dist[RT_SUIT_MAX_MEAS];
	static float anc[RT_MAX_ANCHORS][3];
	double sigma = 0;
	if (o.distances) {
		double m_per_unit = rtc_units_metres(o.units);
		if (rt_suit_layout(&suit, sk, o.distances, &rerr) ||
		    (o.anchors && rt_suit_anchors(&suit, o.anchors, 1.0 / m_per_unit, &rerr))) {
			fprintf(stderr, "retarget-send: %s: %s\n", o.file, rerr.msg);
			return EXIT_BADINPUT;
		}
		for (int k = 0; k < suit.nanchors; k++) {
			/* the suit's anchors are Y up; the stream's axes are the
			 * file's: a Y-up (x, y, z) is a Z-up (x, -z, y) */
			double *a = suit.anchor[k];
			if (o.up == RTC_UP_Z) {
				double y = a[1];
				a[1] = -a[2];
				a[2] = y;
			}
			for (int i = 0; i < 3; i++)
				anc[k][i] = (float)a[i];
		}
		sigma = o.noise_mm * 1e-3 / m_per_unit;
		rt_noise_spec ns = {o.noise_model, sigma, o.dropout, 1.0 / m_per_unit,
				    bvh.frame_time > 0 ? bvh.frame_time : 1.0 / 120, o.seed};
		if (rt_sensor_init(&sensor, &suit, sk, &ns, &rerr)) {
			fprintf(stderr, "retarget-send: %s: %s\n", o.file, rerr.msg);
			return EXIT_BADINPUT;
		}
	}

	char stream[RTC_MAX_NAME + 1];
	if (o.stream) {
		if (strlen(o.stream) > RTC_MAX_NAME)
			return tool_bad("--stream: '%s' is longer than 63 bytes", o.stream);
		snprintf(stream, sizeof stream, "%s", o.stream);
	} else {
		default_stream(o.file, stream, sizeof stream);
	}

	rtc_skeleton rs = {
		.njoints = n,
		.names = namep,
		.parents = parents,
		.offsets = (const float(*)[3])offsets,
		.units = o.units,
		.up = o.up,
		.frame_time = bvh.frame_time > 0 ? bvh.frame_time : 0,
		.rotation_order = orderp,
		.has_position = haspos,
	};
	rtc_sender *snd;
	rtc_err err;
	if ((rc = rtc_sender_open(&snd, o.host, o.port, stream, &rs, &err))) {
		fprintf(stderr, "retarget-send: %s\n", err.msg);
		return rc == RTC_ERR_INVALID || rc == RTC_ERR_LIMIT || rc == RTC_ERR_RESOLVE
			       ? EXIT_BADINPUT
			       : 1;
	}
	rtc_sender_set_announce_interval(snd, o.announce_every);
	if (suit.nanchors &&
	    (rc = rtc_sender_set_anchors(snd, suit.nanchors, (const float(*)[3])anc, &err))) {
		fprintf(stderr, "retarget-send: %s\n", err.msg);
		rtc_sender_close(snd);
		return 1;
	}

	tool_catch_stop();

	double period = o.rate > 0 ? 1.0 / o.rate : o.rate == 0 ? bvh.frame_time : 0;
	long total = o.count > 0 ? o.count : o.loop ? LONG_MAX : bvh.nframes;
	if (!o.loop && total > bvh.nframes)
		total = bvh.nframes;
	if (!o.quiet) {
		fprintf(stderr, "retarget-send: %s: %d joints", o.file, sk->njoints);
		if (nends)
			fprintf(stderr, " + %d End Sites", nends);
		fprintf(stderr, ", %d frames at %.4g Hz, units %s", bvh.nframes,
			bvh.frame_time > 0 ? 1.0 / bvh.frame_time : 0, rtc_units_name(o.units));
		if (o.units_auto)
			fprintf(stderr, plausible ? " (inferred from a %.4g-unit extent)"
						  : " (default: a %.4g-unit extent fits no unit)",
				extent);
		if (o.distances)
			fprintf(stderr,
				"\nretarget-send: distances: %d nodes, %d pairs, %d anchors; noise "
				"%s %g mm, "
				"dropout %g, seed %llu",
				suit.nnodes, suit.npairs, suit.nanchors,
				rt_noise_kind_name(o.noise_model), o.noise_mm, o.dropout,
				(unsigned long long)o.seed);
		fprintf(stderr, "\nretarget-send: stream '%s' -> %s:%d, session %016llx, ", stream,
			o.host, o.port, (unsigned long long)rtc_sender_session(snd));
		if (period > 0)
			fprintf(stderr, "%.4g frames/s\n", 1.0 / period);
		else
			fprintf(stderr, "as fast as possible\n");
	}

	int show = !o.quiet && isatty(STDERR_FILENO);
	static double pos[RT_MAX_JOINTS][3], end[RT_MAX_JOINTS][3];
	static float fpos[RTC_MAX_JOINTS][3];
	int64_t period_ns = (int64_t)llround(period * 1e9);
	int64_t t0 = rtc_now_ns(), start = t0, next_status = t0 + STATUS_EVERY_NS;
	long sent = 0, resyncs = 0, f = 0;
	int status = 0;
	while (sent < total && !tool_stop) {
		if (period_ns > 0) {
			int64_t due = t0 + (int64_t)sent * period_ns;
			int64_t now = rtc_now_ns();
			if (now - due > RESYNC_NS) {
				/* stalled (suspended, overloaded): do not burst */
				t0 = now - (int64_t)sent * period_ns;
				due = now;
				resyncs++;
			}
			struct timespec ts = {(time_t)(due / 1000000000LL), (long)(due % 1000000000LL)};
			while (!tool_stop &&
			       clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR)
				;
			if (tool_stop)
				break;
		}
		const double *frame = bvh.motion + (size_t)f * (size_t)sk->nchannels;
		rt_skel_fk(sk, frame, pos, NULL, end);
		if (o.distances) {
			int nm = rt_sensor_measure(&sensor, &suit, (const double(*)[3])pos, meas,
						   RT_SUIT_MAX_MEAS);
			for (int i = 0; i < nm; i++) {
				dist[i].a = (unsigned)meas[i].a;
				dist[i].b = RT_IS_ANCHOR_NODE(meas[i].b)
						? RTC_ANCHOR_NODE(RT_ANCHOR_INDEX(meas[i].b))
						: (unsigned)meas[i].b;
				dist[i].d = (float)meas[i].d;
				dist[i].confidence = (float)meas[i].conf;
			}
			rc = rtc_sender_send_distances(snd, dist, nm, RTC_NOW, &err);
		} else {
		for (int j = 0; j < n; j++) {
				const double *v =
				    src_of[j] >= 0 ? pos[src_of[j]] : end[-1 - src_of[j]];
			for (int k = 0; k < 3; k++)
				fpos[j][k] = (float)v[k];
		}
			rc = rtc_sender_send(snd, (const float(*)[3])fpos, RTC_NOW, &err);
		}
		if (rc) {
			if (show)
				fputc('\n', stderr);
			fprintf(stderr, "retarget-send: %s: frame %ld: %s\n", o.file, f, err.msg);
			status = rc == RTC_ERR_INVALID ? EXIT_BADINPUT : 1;
			break;
		}
		sent++;
		if (++f >= bvh.nframes)
			f = 0;
		if (show) {
			int64_t now = rtc_now_ns();
			if (now >= next_status) {
				rtc_sender_stats st;
				rtc_sender_get_stats(snd, &st);
				fprintf(stderr, "\r%s: frame %ld/%d  sent %ld  %.1f/s  %s\033[K", stream,
					f ? f : bvh.nframes, bvh.nframes, sent,
					rate_of(sent, (now - start) / 1e9),
					st.refused && !st.announce_requests ? "(no daemon answering)" : "");
				next_status = now + STATUS_EVERY_NS;
			}
		}
	}
	/* let the last datagrams go before the socket closes */
	rtc_sender_poll(snd, 0, &err);
	if (show)
		fputc('\n', stderr);
	if (!o.quiet) {
		rtc_sender_stats st;
		rtc_sender_get_stats(snd, &st);
		double secs = (rtc_now_ns() - start) / 1e9;
		fprintf(stderr,
			"retarget-send: %s%ld frames in %.2f s (%.1f/s), %llu datagrams, %llu "
			"announcements, %llu announce requests",
			tool_stop ? "stopped: " : "", sent, secs, rate_of(sent, secs),
			(unsigned long long)st.datagrams, (unsigned long long)st.announces,
			(unsigned long long)st.announce_requests);
		if (resyncs)
			fprintf(stderr, ", %ld stalls", resyncs);
		fputc('\n', stderr);
		if (st.refused && !st.announce_requests)
			fprintf(stderr,
				"retarget-send: warning: nothing is listening at %s:%d (connection "
				"refused)\n",
				o.host, o.port);
	}
	rtc_sender_close(snd);
	rt_bvh_free(&bvh);
	return status;
}
