/* retarget-sub: subscribe to retargetd and record what it publishes.
 *
 *   retarget-sub [--from HOST:PORT] [--stream NAME]... [--record OUT.bvh]
 *                [--jsonl OUT.jsonl] [--count N] [--timeout S]
 *
 * Prints a live one-line status on stderr when it is a terminal (poses,
 * rate, publish -> receipt latency p50 on this host's CLOCK_MONOTONIC, lost
 * poses). --record writes the retargeted motion as a BVH of the target
 * skeleton the daemon announced (its joints, offsets, channel layout and
 * End Sites; root position from the pose's root, rotations to Euler angles
 * in each joint's channel order); --jsonl one JSON object per pose. Both
 * are written as the poses come to OUT.partial (synced every second; see
 * recfile.h) and renamed to OUT when the run ends: after --count poses,
 * --timeout seconds without a pose, or SIGINT / SIGTERM. After a crash,
 * --recover OUT.partial makes OUT of what was written.
 *
 * Exit status: 0 done, 2 bad input, 1 failure (no daemon answer or pose
 * before --timeout, refused by the daemon, files not written).
 */
#include <errno.h>
#include <getopt.h>
#include <limits.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "recfile.h"
#include "rt_bvh.h"
#include "rt_math.h"
#include "rtc.h"
#include "tool.h"
#include "vmc_recv.h"

#define STATUS_EVERY_NS 250000000LL
#define WINDOW 1024		/* latencies in the live p50 */
#define HIST_BINS 200000	/* 1 us bins up to 200 ms */

static const char usage_text[] =
	"Usage: retarget-sub [options]\n"
	"\n"
	"Subscribe to retargetd's retargeted poses; show a live status line and\n"
	"record them as BVH of the target skeleton and/or JSON lines.\n"
	"\n"
	"  -f, --from HOST:PORT   the daemon (default 127.0.0.1:7650)\n"
	"  -s, --stream NAME      subscribe to stream NAME (repeatable, up to 32;\n"
	"                         default: all streams)\n"
	"  -r, --record OUT.bvh   record one stream (the first --stream, or the first\n"
	"                         to arrive) as BVH of its target skeleton\n"
	"  -j, --jsonl OUT.jsonl  one JSON object per pose: stream, session, sequence,\n"
	"                         clocks, root, rotations, positions, solver figures\n"
	"  -n, --count N          stop after N poses\n"
	"  -t, --timeout S        stop when no pose has come for S seconds\n"
	"  -c, --content C        rotations, positions or both (default both; --record\n"
	"                         needs rotations)\n"
	"      --vmc ADDR:PORT    be a VMC Marionette instead: listen for Performers\n"
	"                         (VSeeFace, retarget-send --vmc, retargetd --vmc-out;\n"
	"                         usually port 39539); --jsonl: a line per bundle\n"
	"                         (from, t, root, bones as sent), --record: the first\n"
	"                         Performer's bones as BVH (metres, right-handed)\n"
	"  -q, --quiet            no status line or summary\n"
	"      --recover FILE     after a crash: make OUT of OUT.partial (every\n"
	"                         complete frame or line), then remove OUT.partial\n"
	"  -h, --help             this help\n"
	"  -V, --version          print the version\n"
	"\n"
	"Files are written as the poses come to OUT.partial (synced to disk every\n"
	"second) and renamed to OUT at the end (after --count poses, --timeout, SIGINT\n"
	"or SIGTERM); after a crash or power loss, --recover OUT.partial keeps all but\n"
	"the last second at most. Latency is publish -> receipt on this\n"
	"host's CLOCK_MONOTONIC (the daemon must run on the same host).\n"
	"Exit status: 0 done, 2 bad input, 1 failure (nothing received before\n"
	"--timeout, refused by the daemon, files not written).\n";

typedef struct opts {
	char host[256];
	int port;
	const char *streams[32];
	int nstreams;
	const char *record, *jsonl, *recover;
	const char *vmc; /* --vmc ADDR:PORT: a VMC Marionette instead */
	long count;
	double timeout;
	unsigned content;
	int quiet;
} opts;


static int parse_args(int argc, char **argv, opts *o)
{
	static const struct option lo[] = {
		{"from", required_argument, 0, 'f'},
		{"stream", required_argument, 0, 's'},
		{"record", required_argument, 0, 'r'},
		{"jsonl", required_argument, 0, 'j'},
		{"count", required_argument, 0, 'n'},
		{"timeout", required_argument, 0, 't'},
		{"content", required_argument, 0, 'c'},
		{"vmc", required_argument, 0, 256},
		{"quiet", no_argument, 0, 'q'},
		{"help", no_argument, 0, 'h'},
		{"version", no_argument, 0, 'V'},
		{"recover", required_argument, 0, 'R'},
		{0, 0, 0, 0},
	};
	rtc_err err;
	int c;

	memset(o, 0, sizeof *o);
	snprintf(o->host, sizeof o->host, "%s", RTC_DEFAULT_HOST);
	o->port = RTC_DEFAULT_PORT;
	o->count = -1;
	o->timeout = -1;
	opterr = 0;
	while ((c = getopt_long(argc, argv, ":f:s:r:j:n:t:c:qhV", lo, NULL)) != -1) {
		switch (c) {
		case 'f':
			if (rtc_parse_hostport(optarg, o->host, sizeof o->host, &o->port, &err))
				return tool_bad("--from: %s", err.msg);
			break;
		case 's': {
			size_t l = strlen(optarg);
			if (!l || l > RTC_MAX_NAME)
				return tool_bad("--stream: '%s' is not 1..63 bytes", optarg);
			for (size_t i = 0; i < l; i++)
				if ((unsigned char)optarg[i] < 0x20 || optarg[i] == 0x7f)
					return tool_bad("--stream: '%s' has a control character", optarg);
			if (o->nstreams >= 32)
				return tool_bad("%stoo many --stream options (32 at most)", "");
			o->streams[o->nstreams++] = optarg;
			break;
		}
		case 'r': o->record = optarg; break;
		case 'j': o->jsonl = optarg; break;
		case 'n': {
			long v;
			if (tool_parse_long(optarg, 1, &v))
				return tool_bad("--count: '%s' is not a positive integer", optarg);
			o->count = v;
			break;
		}
		case 't': {
			double v;
			if (tool_parse_double(optarg, &v) || v <= 0 || v > 1e6)
				return tool_bad("--timeout: '%s' is not a number of seconds > 0", optarg);
			o->timeout = v;
			break;
		}
		case 'c':
			if (!strcmp(optarg, "rotations"))
				o->content = RTC_CONTENT_ROTATIONS;
			else if (!strcmp(optarg, "positions"))
				o->content = RTC_CONTENT_POSITIONS;
			else if (!strcmp(optarg, "both"))
				o->content = 0;
			else
				return tool_bad("--content: '%s' is not rotations, positions or both",
					   optarg);
			break;
		case 256: {
			char h[256];
			int pt;
			if (rtc_parse_hostport(optarg, h, sizeof h, &pt, &err))
				return tool_bad("--vmc: %s", err.msg);
			o->vmc = optarg;
			break;
		}
		case 'q': o->quiet = 1; break;
		case 'R': o->recover = optarg; break;
		case 'h': tool_help(usage_text);
		case 'V': tool_version(RT_VERSION);
		default: return tool_bad_option(c, argv);
		}
	}
	if (optind < argc)
		return tool_bad("unexpected argument '%s'", argv[optind]);
	if (o->recover && (o->record || o->jsonl))
		return tool_bad("%s--recover takes no --record / --jsonl", "");
	if (o->record && o->content == RTC_CONTENT_POSITIONS)
		return tool_bad("%s--record needs rotations: use --content rotations or both", "");
	if (o->record && o->jsonl && !strcmp(o->record, o->jsonl))
		return tool_bad("--record and --jsonl are the same file '%s'", o->record);
	return 0;
}

/* ---------------------------------------------------------- recording */

typedef struct recording {
	char stream[RTC_MAX_NAME + 1]; /* "" until chosen */
	uint32_t hash;
	int have_skel;
	rt_skeleton skel;
	double frame_time;    /* the target's, or 0: estimated from the clocks */
	double row[RT_MAX_JOINTS * 6];
	long nframes;
	long count_at, time_at; /* the header's patched fields */
	long skipped_no_target, skipped_other_skel, skipped_range;
	int64_t first_capture, last_capture;
	int failed;           /* the skeleton cannot be written: why said */
} recording;

/* The target skeleton as an rt_skeleton: position channels (X Y Z) first
 * where it has them, then the rotation channels in its order. */
static void skeleton_from_target(rt_skeleton *s, const rtc_target *t)
{
	int base = 0;

	memset(s, 0, sizeof *s);
	s->njoints = t->njoints;
	for (int j = 0; j < t->njoints; j++) {
		rt_joint *J = &s->joints[j];
		snprintf(J->name, sizeof J->name, "%s", t->names[j]);
		J->parent = t->parents[j];
		for (int k = 0; k < 3; k++) {
			J->offset[k] = t->offsets[j][k];
			J->end_offset[k] = t->end_offsets[j][k];
		}
		J->has_end = t->has_end[j];
		J->nchan = 0;
		if (t->has_position[j]) {
			J->chan[J->nchan++] = RT_CH_XPOS;
			J->chan[J->nchan++] = RT_CH_YPOS;
			J->chan[J->nchan++] = RT_CH_ZPOS;
		}
		for (const char *c = t->rotation_order[j]; *c && J->nchan < 6; c++)
			J->chan[J->nchan++] = (unsigned char)(RT_CH_XROT + (*c - 'X'));
		J->chan_base = base;
		base += J->nchan;
	}
	s->nchannels = base;
}

/* The shortest decimal that reads back as the float f, as a double: a
 * target's frame time of 0.0083333f is written 0.0083333, not
 * 0.0083333002403378487. */
static double float_decimal(float f)
{
	char buf[32];
	for (int p = 1; p <= 9; p++) {
		snprintf(buf, sizeof buf, "%.*g", p, (double)f);
		if (strtof(buf, NULL) == f)
			break;
	}
	return strtod(buf, NULL);
}

/* The Frame Time to write: the target's, else estimated from the capture
 * clocks of the frames so far, else 1/120 s. */
static double record_frame_time(const recording *r)
{
	double ft = r->frame_time;
	if (!(ft >= RT_BVH_MIN_FRAME_TIME && ft <= RT_BVH_MAX_FRAME_TIME) && r->nframes > 1 &&
	    r->last_capture > r->first_capture)
		ft = (double)(r->last_capture - r->first_capture) / 1e9 / (double)(r->nframes - 1);
	if (!(ft >= RT_BVH_MIN_FRAME_TIME && ft <= RT_BVH_MAX_FRAME_TIME))
		ft = 1.0 / 120;
	return ft;
}

/* The header's count and Frame Time made true for what was written, then
 * (once a second, or forced) synced to disk. */
static int record_sync(recording *r, recfile *f, int64_t now, int force)
{
	if (r->have_skel && !r->failed) {
		char cnt[RT_BVH_COUNT_WIDTH + 1], ft[RT_BVH_TIME_WIDTH + 1];
		if (!force && now - f->last_sync_ns < RECFILE_SYNC_NS)
			return 0;
		if (rt_bvh_format_count(cnt, r->nframes) ||
		    rt_bvh_format_time(ft, record_frame_time(r)) ||
		    recfile_patch(f, r->count_at, cnt, RT_BVH_COUNT_WIDTH) ||
		    recfile_patch(f, r->time_at, ft, RT_BVH_TIME_WIDTH))
			return -1;
	}
	return recfile_sync(f, now, force);
}

/* One pose into the BVH: the header first (at the first pose with its
 * target skeleton), then one frame line, handed to the kernel at once.
 * Returns 0, 1 when the recording cannot go on (why printed), 2 when the
 * file is full (RT_BVH_MAX_FRAMES), -1 on a write error. */
static int record_pose(recording *r, recfile *f, const rtc_pose *p)
{
	if (r->failed)
		return 1;
	if (!r->have_skel) {
		if (!p->target) {
			r->skipped_no_target++;
			return 0;
		}
		skeleton_from_target(&r->skel, p->target);
		r->hash = p->target->skeleton_hash;
		r->frame_time = float_decimal(p->target->frame_time);
		r->have_skel = 1;
		rt_err err;
		if (rt_bvh_write_check(&r->skel, NULL, 0, record_frame_time(r), &err)) {
			fprintf(stderr, "retarget-sub: %s: cannot record the target skeleton of '%s' "
				"as BVH: %s\n", f->path, r->stream, err.msg);
			r->failed = 1;
			return 1;
		}
		int rc = rt_bvh_write_header(f->f, &r->skel, record_frame_time(r), &r->count_at,
					     &r->time_at);
		if (rc || recfile_flush(f))
			return -1;
	}
	if (p->skeleton_hash != r->hash || p->njoints != r->skel.njoints || !p->rotations) {
		r->skipped_other_skel++;
		return 0;
	}
	if (r->nframes >= RT_BVH_MAX_FRAMES) {
		fprintf(stderr, "retarget-sub: %s: %d frames, the most a BVH may hold "
			"(RT_BVH_MAX_FRAMES): recording stopped\n", f->path, RT_BVH_MAX_FRAMES);
		return 2;
	}
	double *row = r->row;
	for (int j = 0; j < r->skel.njoints; j++) {
		const rt_joint *J = &r->skel.joints[j];
		double q[4] = {p->rotations[j][0], p->rotations[j][1], p->rotations[j][2],
			       p->rotations[j][3]};
		rt_qnormalize(q);
		/* position channels: the root's position, or a joint's offset */
		for (int k = 0; k < J->nchan; k++)
			if (J->chan[k] <= RT_CH_ZPOS)
				row[J->chan_base + k] = j == 0 ? p->root[J->chan[k]]
							       : J->offset[J->chan[k]];
		rt_joint_set_rotation(J, q, row);
	}
	int rc = rt_bvh_write_frame(f->f, &r->skel, row);
	if (rc == RT_ERR_INVALID) { /* a root beyond 1e9 units: not a BVH value */
		r->skipped_range++;
		return 0;
	}
	if (rc || recfile_flush(f))
		return -1;
	if (!r->nframes)
		r->first_capture = p->capture_ns;
	r->last_capture = p->capture_ns;
	r->nframes++;
	return 0;
}

/* ------------------------------------------------------------ JSONL */

static void json_string(FILE *f, const char *s)
{
	fputc('"', f);
	for (; *s; s++) {
		unsigned char c = (unsigned char)*s;
		if (c == '"' || c == '\\')
			fprintf(f, "\\%c", c);
		else if (c < 0x20 || c == 0x7f)
			fprintf(f, "\\u%04x", c);
		else
			fputc(c, f);
	}
	fputc('"', f);
}

static void write_json(FILE *f, const rtc_pose *p)
{
	fputs("{\"stream\":", f);
	json_string(f, p->stream);
	fprintf(f,
		",\"session\":\"%016llx\",\"sequence\":%llu,\"skeleton_hash\":\"%08x\","
		"\"capture_ns\":%lld,\"receive_ns\":%lld,\"publish_ns\":%lld,\"local_ns\":%lld,"
		"\"njoints\":%d,\"parts\":%d,\"root\":[%.7g,%.7g,%.7g]",
		(unsigned long long)p->session, (unsigned long long)p->sequence, p->skeleton_hash,
		(long long)p->capture_ns, (long long)p->receive_ns, (long long)p->publish_ns,
		(long long)p->local_ns, p->njoints, p->parts, p->root[0], p->root[1], p->root[2]);
	if (p->rotations) {
		fputs(",\"rotations\":[", f);
		for (int j = 0; j < p->njoints; j++)
			fprintf(f, "%s[%.7g,%.7g,%.7g,%.7g]", j ? "," : "", p->rotations[j][0],
				p->rotations[j][1], p->rotations[j][2], p->rotations[j][3]);
		fputc(']', f);
	}
	if (p->positions) {
		fputs(",\"positions\":[", f);
		for (int j = 0; j < p->njoints; j++)
			fprintf(f, "%s[%.7g,%.7g,%.7g]", j ? "," : "", p->positions[j][0],
				p->positions[j][1], p->positions[j][2]);
		fputc(']', f);
	}
	fprintf(f,
		",\"solver\":{\"iterations\":%u,\"stress\":%.7g,\"solve_us\":%.7g,"
		"\"deadline_hit\":%s,\"flips_repaired\":%u,\"converged\":%s}}\n",
		p->solver.iterations, p->solver.stress, p->solver.solve_us,
		p->solver.deadline_hit ? "true" : "false", p->solver.flips_repaired,
		p->solver.converged ? "true" : "false");
}

/* ---------------------------------------------------------- latency */

typedef struct lat {
	double window[WINDOW];
	long nwin, n;
	uint32_t *hist; /* 1 us bins, last one: beyond */
} lat;

static void lat_add(lat *l, double us)
{
	l->window[l->nwin++ % WINDOW] = us;
	if (l->hist) {
		long b = us < 0 ? 0 : (long)us;
		l->hist[b < HIST_BINS ? b : HIST_BINS - 1]++;
	}
	l->n++;
}

static int cmp_double(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return (x > y) - (x < y);
}

static double lat_window_p50(const lat *l)
{
	double tmp[WINDOW];
	long n = l->nwin < WINDOW ? l->nwin : WINDOW;
	if (!n)
		return 0;
	memcpy(tmp, l->window, sizeof(double) * (size_t)n);
	qsort(tmp, (size_t)n, sizeof(double), cmp_double);
	return tmp[n / 2];
}

static double lat_pct(const lat *l, double q)
{
	long want = (long)ceil(q * (double)l->n), acc = 0;
	if (!l->hist || !l->n)
		return 0;
	if (want < 1)
		want = 1;
	for (long b = 0; b < HIST_BINS; b++)
		if ((acc += l->hist[b]) >= want)
			return (double)b + 0.5;
	return HIST_BINS;
}

/* --------------------------------------------------------------- main */

int main(int argc, char **argv)
{
	tool_set_name("retarget-sub");
	opts o;
	int rc = parse_args(argc, argv, &o);
	if (rc)
		return rc;

	if (o.recover)
		return recfile_recover("retarget-sub", o.recover, NULL);
	if (o.vmc) {
		if (o.nstreams || o.content)
			return tool_bad("--vmc: not with %s (a Marionette takes every Performer)",
			                o.nstreams ? "--stream" : "--content");
		return vmc_sub_run(o.vmc, o.jsonl, o.record, o.count, o.timeout, o.quiet);
	}

	recfile ob = {0}, oj = {0};
	if (o.record && recfile_open(&ob, "retarget-sub", o.record))
		return 1;
	if (o.jsonl && recfile_open(&oj, "retarget-sub", o.jsonl)) {
		recfile_abort(&ob);
		return 1;
	}

	rtc_subscriber *sub;
	rtc_err err;
	if ((rc = rtc_subscriber_open(&sub, o.host, o.port, o.streams, o.nstreams, o.content,
				      &err))) {
		fprintf(stderr, "retarget-sub: %s\n", err.msg);
		recfile_abort(&ob);
		recfile_abort(&oj);
		return rc == RTC_ERR_INVALID || rc == RTC_ERR_LIMIT || rc == RTC_ERR_RESOLVE
			       ? EXIT_BADINPUT
			       : 1;
	}

	tool_catch_stop();

	static recording rec;
	static lat l_pub, l_e2e;
	l_pub.hist = calloc(HIST_BINS, sizeof *l_pub.hist);
	l_e2e.hist = calloc(HIST_BINS, sizeof *l_e2e.hist);
	if (o.record && o.nstreams)
		snprintf(rec.stream, sizeof rec.stream, "%s", o.streams[0]);

	int show = !o.quiet && isatty(STDERR_FILENO);
	int64_t start = rtc_now_ns(), last_pose = start, next_status = start;
	int64_t timeout_ns = o.timeout > 0 ? (int64_t)(o.timeout * 1e9) : -1;
	long poses = 0, nstreams_seen = 0;
	int status = 0, e2e_ok = 1;
	const char *why = NULL;
	char seen[64][RTC_MAX_NAME + 1];

	while (!tool_stop) {
		int64_t now = rtc_now_ns();
		if (timeout_ns > 0 && now - last_pose >= timeout_ns) {
			why = "timeout";
			break;
		}
		int wait = 100;
		if (timeout_ns > 0) {
			int64_t left = (timeout_ns - (now - last_pose)) / 1000000 + 1;
			if (left < wait)
				wait = (int)left;
		}
		rtc_event ev;
		rc = rtc_subscriber_next(sub, wait, &ev, &err);
		if (rc < 0) {
			fprintf(stderr, "%sretarget-sub: %s\n", show ? "\n" : "", err.msg);
			status = 1;
			break;
		}
		if (rc == 1 && ev.type == RTC_EV_ERROR) {
			if (show)
				fputc('\n', stderr);
			fprintf(stderr, "retarget-sub: %s:%d: daemon error %d: %s\n", o.host, o.port,
				ev.error_code, ev.error_message);
			if (ev.error_code == RTC_DAEMON_TOO_MANY_SUBSCRIBERS ||
			    ev.error_code == RTC_DAEMON_BAD_VERSION) {
				status = 1;
				break;
			}
		} else if (rc == 1 && ev.type == RTC_EV_TARGET && !o.quiet) {
			if (show)
				fputc('\n', stderr);
			fprintf(stderr, "retarget-sub: stream '%s': target skeleton of %d joints (%s)\n",
				ev.target->stream, ev.target->njoints,
				rtc_units_name(ev.target->units) ? rtc_units_name(ev.target->units)
								 : "?");
		} else if (rc == 1 && ev.type == RTC_EV_POSE) {
			const rtc_pose *p = ev.pose;
			last_pose = p->local_ns;
			poses++;
			int known = 0;
			for (long i = 0; i < nstreams_seen && i < 64; i++)
				known |= !strcmp(seen[i], p->stream);
			if (!known && nstreams_seen < 64)
				snprintf(seen[nstreams_seen++], sizeof seen[0], "%s", p->stream);
			lat_add(&l_pub, (double)(p->local_ns - p->publish_ns) / 1e3);
			double e2e = (double)(p->local_ns - p->capture_ns) / 1e3;
			if (e2e < 0 || e2e > 1e7)
				e2e_ok = 0; /* not this host's monotonic clock */
			else
				lat_add(&l_e2e, e2e);
			if (oj.f) {
				write_json(oj.f, p);
				if (recfile_flush(&oj)) {
					status = 1;
					break;
				}
			}
			if (ob.f) {
				if (!rec.stream[0]) {
					snprintf(rec.stream, sizeof rec.stream, "%s", p->stream);
					if (!o.quiet)
						fprintf(stderr, "%sretarget-sub: recording stream '%s'\n",
							show ? "\n" : "", rec.stream);
				}
				int r = strcmp(rec.stream, p->stream) ? 0 : record_pose(&rec, &ob, p);
				if (r == 2) {
					why = "full";
					break;
				}
				if (r) {
					if (r < 0)
						fprintf(stderr, "retarget-sub: %s: write failed: %s\n",
							o.record, strerror(ob.err ? ob.err : errno));
					status = 1;
					break;
				}
			}
			if (o.count > 0 && poses >= o.count) {
				why = "count";
				break;
			}
		}
		now = rtc_now_ns();
		/* once a second: the BVH header made true, both files synced */
		if ((ob.f && record_sync(&rec, &ob, now, 0)) || (oj.f && recfile_sync(&oj, now, 0))) {
			fprintf(stderr, "%sretarget-sub: write failed: %s\n", show ? "\n" : "",
				strerror(ob.err ? ob.err : oj.err));
			status = 1;
			break;
		}
		if (show && now >= next_status) {
			rtc_subscriber_stats st;
			rtc_subscriber_get_stats(sub, &st);
			double secs = (now - start) / 1e9;
			if (!poses)
				fprintf(stderr, "\rretarget-sub: %s at %s:%d ...\033[K",
					rtc_subscriber_verified(sub) ? "subscribed, waiting for poses"
								     : "waiting for the daemon",
					o.host, o.port);
			else
				fprintf(stderr,
					"\r%ld poses  %ld stream%s  %.1f/s  latency p50 %.3f ms  lost "
					"%llu\033[K",
					poses, nstreams_seen, nstreams_seen == 1 ? "" : "s",
					secs > 0 ? poses / secs : 0, lat_window_p50(&l_pub) / 1e3,
					(unsigned long long)st.lost);
			next_status = now + STATUS_EVERY_NS;
		}
	}
	if (show)
		fputc('\n', stderr);

	rtc_subscriber_stats st;
	rtc_subscriber_get_stats(sub, &st);
	rtc_subscriber_close(sub);

	if (!poses && status == 0) {
		fprintf(stderr, "retarget-sub: no pose from %s:%d%s\n", o.host, o.port,
			!st.cookies ? " (the daemon never answered)" : "");
		if (why)
			status = 1;
	}
	/* the files */
	if (oj.f) {
		if (poses && recfile_commit(&oj))
			status = 1;
		else if (!poses)
			recfile_abort(&oj);
	}
	if (ob.f) {
		if (rec.nframes > 0) {
			/* the count and Frame Time made final, synced, renamed */
			if (record_sync(&rec, &ob, rtc_now_ns(), 1) || recfile_commit(&ob)) {
				if (ob.f) /* record_sync failed: commit reports it */
					recfile_commit(&ob);
				status = 1;
			}
		} else {
			recfile_abort(&ob);
			if (poses) {
				fprintf(stderr,
					"retarget-sub: %s: not written: no pose of stream '%s' with its "
					"target skeleton arrived\n",
					o.record, rec.stream);
				status = 1;
			}
		}
	}

	if (!o.quiet) {
		double secs = (rtc_now_ns() - start) / 1e9;
		fprintf(stderr, "retarget-sub: %s%ld poses from %ld stream%s in %.2f s", tool_stop ? "stopped: " : "",
			poses, nstreams_seen, nstreams_seen == 1 ? "" : "s", secs);
		if (poses) {
			fprintf(stderr, "; publish->receipt p50 %.3f ms p99 %.3f ms",
				lat_pct(&l_pub, 0.5) / 1e3, lat_pct(&l_pub, 0.99) / 1e3);
			if (e2e_ok && l_e2e.n)
				fprintf(stderr, "; capture->receipt p50 %.3f ms p99 %.3f ms",
					lat_pct(&l_e2e, 0.5) / 1e3, lat_pct(&l_e2e, 0.99) / 1e3);
		}
		fprintf(stderr, "; lost %llu, late %llu, incomplete %llu\n",
			(unsigned long long)st.lost, (unsigned long long)st.late,
			(unsigned long long)st.incomplete);
		if (o.record && rec.nframes)
			fprintf(stderr, "retarget-sub: %s: %ld frames of '%s' (%d joints)%s%s\n",
				o.record, rec.nframes, rec.stream, rec.skel.njoints,
				rec.skipped_no_target || rec.skipped_other_skel
					? " (some poses skipped: no or another target skeleton)"
					: "",
				rec.skipped_range ? " (some poses skipped: a root position beyond "
						    "the BVH range, 1e9)"
						  : "");
		if (o.jsonl && poses)
			fprintf(stderr, "retarget-sub: %s: %ld poses\n", o.jsonl, poses);
	}
	free(l_pub.hist);
	free(l_e2e.hist);
	return status;
}
