/* Unit tests for the sensor-device code that runs without a device:
 *
 *   - [devices] / [device NAME] configuration: every key, every error with
 *     its file and line, and the checks once the file is read
 *   - rd_devices_prepare: wearer skeleton, default layout and node lists,
 *     anchors (units, Z up), and its errors
 *   - the lock-free ring (rd_ring.c): fill, full, wrap, and a two-thread
 *     stress run that checks order and loss accounting
 *   - the manager's state machine (rd_device.c) through a fake backend and
 *     a recording sink: matching (VID:PID, serial, one device a section),
 *     reports to distances (nodes, anchors, units, confidence, unmapped
 *     ids), sequence and clock unwrapping, position frames to pairs, the
 *     garbage rule (a run of 8, 32 in 256, oversized, short) with its log
 *     line, the ban until unplugged, unplug and reconnect, open failures,
 *     identification, SIGHUP with unchanged and changed sections, and the
 *     status and counters text.
 *
 * rd_dev_input is the function both backends hand every report to (the
 * hidraw reader's ring is drained into it; libusb's callbacks call it), so
 * what is fed here is what a device sends. test_device_hid.c runs the
 * hidraw backend itself, its thread and ring, on an emulated hidapi.
 */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <fcntl.h>
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "rd_config.h"
#include "rd_device.h"
#include "rd_log.h"
#include "rd_ring.h"

#define WEARER RT_TEST_DATA "/cmu-mb_13_29-short.bvh"

/* ------------------------------------------------------------ helpers */

static char tmpdir[64];

static const char *write_file(const char *name, const char *text)
{
	static char path[128];
	if (!tmpdir[0]) {
		snprintf(tmpdir, sizeof tmpdir, "/tmp/test_device.XXXXXX");
		assert_non_null(mkdtemp(tmpdir));
	}
	snprintf(path, sizeof path, "%s/%s", tmpdir, name);
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs(text, f);
	fclose(f);
	return path;
}

static int build(rd_config *c, const char *text, rt_err *err)
{
	rd_cli cli;
	rd_cli_init(&cli);
	cli.config = write_file("d.conf", text);
	return rd_config_build(c, &cli, err);
}

/* stderr into a file while the code under test logs */
static int cap_fd = -1, saved_fd = -1;
static char logbuf[1 << 16];

static void cap_begin(void)
{
	fflush(stderr);
	char p[128];
	snprintf(p, sizeof p, "%s/log", tmpdir[0] ? tmpdir : "/tmp");
	cap_fd = open(p, O_RDWR | O_CREAT | O_TRUNC, 0600);
	assert_true(cap_fd >= 0);
	saved_fd = dup(2);
	dup2(cap_fd, 2);
}

static const char *cap_end(void)
{
	fflush(stderr);
	dup2(saved_fd, 2);
	close(saved_fd);
	lseek(cap_fd, 0, SEEK_SET);
	ssize_t n = read(cap_fd, logbuf, sizeof logbuf - 1);
	logbuf[n > 0 ? n : 0] = 0;
	close(cap_fd);
	return logbuf;
}

static int count_lines(const char *log, const char *needle)
{
	int n = 0;
	for (const char *p = log; (p = strstr(p, needle)); p++)
		n++;
	return n;
}

/* -------------------------------------------------------- configuration */

static const char *suit_cfg = "[device suit1]\n"
                              "match = 1209:7650\n"
                              "skeleton = " WEARER "\n"
                              "units = cmu\n";

static void test_config_keys(void **state)
{
	(void)state;
	static rd_config c;
	rt_err err;
	assert_int_equal(build(&c, "[daemon]\nlog_level = info\n", &err), 0);
	assert_int_equal(c.devices.ndevices, 0);
	assert_int_equal(c.devices.enabled, 1);
	assert_int_equal(c.devices.rescan_ms, 1000);

	int rc = build(&c,
	               "[devices]\nenabled = no\nrescan_ms = 250\n"
	               "[device suit1]\n"
	               "match = 1209:7650\n"
	               "serial = SN 0042\n"
	               "stream = actor1\n"
	               "skeleton = " WEARER "\n"
	               "units = centimetres\n"
	               "up = z\n"
	               "nodes = Hips,Head,LeftHand,RightHand\n"
	               "anchors = 1,2,3; -1,2,-3\n"
	               "rate_hz = 120\n"
	               "[device tracker]\n"
	               "match = ABCD:ef01\n"
	               "skeleton = " WEARER "\n"
	               "units = in\n",
	               &err);
	assert_int_equal(rc, 0);
	const rd_devices_cfg *d = &c.devices;
	assert_int_equal(d->enabled, 0);
	assert_int_equal(d->rescan_ms, 250);
	assert_int_equal(d->ndevices, 2);
	assert_string_equal(d->dev[0].name, "suit1");
	assert_int_equal(d->dev[0].vid, 0x1209);
	assert_int_equal(d->dev[0].pid, 0x7650);
	assert_string_equal(d->dev[0].serial, "SN 0042");
	assert_string_equal(rd_device_stream(&d->dev[0]), "actor1");
	assert_int_equal(d->dev[0].units, 1);
	assert_int_equal(d->dev[0].up_z, 1);
	assert_string_equal(d->dev[0].nodes, "Hips,Head,LeftHand,RightHand");
	assert_string_equal(d->dev[0].anchors, "1,2,3; -1,2,-3");
	assert_int_equal(d->dev[0].rate_hz, 120);
	assert_int_equal(d->dev[1].vid, 0xABCD);
	assert_int_equal(d->dev[1].pid, 0xEF01);
	assert_string_equal(rd_device_stream(&d->dev[1]), "tracker"); /* default: its name */
	assert_int_equal(d->dev[1].units, 3);
	assert_int_equal(d->dev[1].up_z, 0);
	assert_int_equal(d->dev[1].serial[0], 0);

	assert_int_equal(rd_units_parse("m"), 0);
	assert_int_equal(rd_units_parse("mm"), 2);
	assert_int_equal(rd_units_parse("cmu"), 4);
	assert_int_equal(rd_units_parse("furlong"), -1);
	assert_true(fabs(rd_units_metres(4) - 0.056444) < 1e-5);
}

static void expect_error(const char *text, const char *want)
{
	static rd_config c;
	rt_err err;
	memset(&err, 0, sizeof err);
	int rc = build(&c, text, &err);
	if (rc == 0)
		fail_msg("accepted: %s", text);
	if (!strstr(err.msg, want))
		fail_msg("'%s' does not say '%s'", err.msg, want);
}

static void test_config_errors(void **state)
{
	(void)state;
	expect_error("[devices]\nenabled = maybe\n",
	             ":2: [devices] enabled: 'maybe' is not yes or no");
	expect_error("[devices]\nrescan_ms = 5\n",
	             "rescan_ms: '5' is not an integer in 100..600000");
	expect_error("[devices]\nsocket = 1\n", "[devices]: unknown key 'socket'");
	expect_error("[device a]\nmatch = 12:zz\n", ":2: [device a] match: '12:zz' is not VID:PID");
	expect_error("[device a]\nmatch = 1209\n", "is not VID:PID");
	expect_error("[device a]\nmatch = 12345:1\n", "is not VID:PID");
	expect_error("[device a]\nmatch = :7650\n", "is not VID:PID");
	expect_error("[device a]\nmatch = 1209:7650\ncolour = red\n",
	             ":3: [device a]: unknown key 'colour'");
	expect_error("[device a]\nunits = furlongs\n",
	             "units: 'furlongs' is not m, cm, mm, in or cmu");
	expect_error("[device a]\nup = x\n", "up: 'x' is not y or z");
	expect_error("[device a]\nrate_hz = 70000\n", "rate_hz: '70000'");
	expect_error("[device a]\nrate_hz = -1\n", "rate_hz");
	expect_error("[device a]\nstream = \x01x\n", "stream");
	expect_error("[device ]\nmatch = 1209:7650\n", "device name empty");
	/* once the file is read */
	expect_error("[device a]\nskeleton = x.bvh\nunits = m\n", "[device a]: no match = VID:PID");
	expect_error("[device a]\nmatch = 1209:7650\nunits = m\n", "[device a]: no skeleton =");
	expect_error("[device a]\nmatch = 1209:7650\nskeleton = x.bvh\n", "[device a]: no units =");
	expect_error("[device a]\nmatch = 1:2\nskeleton = x.bvh\nunits = m\nstream = s\n"
	             "[device b]\nmatch = 1:3\nskeleton = x.bvh\nunits = m\nstream = s\n",
	             "[device b]: stream 's' is already fed by [device a]");
	expect_error("[device a]\nmatch = 1:2\nskeleton = x.bvh\nunits = m\n"
	             "[device b]\nmatch = 1:3\nskeleton = x.bvh\nunits = m\nstream = a\n",
	             "already fed by [device a]");
	char big[4096] = "";
	for (int i = 0; i <= RD_MAX_DEVICES; i++)
		snprintf(big + strlen(big), sizeof big - strlen(big),
		         "[device d%d]\nmatch = 1:%d\n", i, i);
	expect_error(big, "more than 16 [device] sections");
}

/* --------------------------------------------------------------- prepare */

static void test_prepare(void **state)
{
	(void)state;
	static rd_config c;
	rt_err err;
	rd_devspecs ds;
	assert_int_equal(build(&c, suit_cfg, &err), 0);
	assert_int_equal(rd_devices_prepare(&ds, &c.devices, &err), 0);
	assert_int_equal(ds.n, 1);
	rd_devspec *s = ds.spec[0];
	assert_int_equal(s->wearer.njoints, 31);
	assert_int_equal(s->suit.nnodes, 17); /* the default layout, every site on CMU */
	assert_int_equal(s->suit.nanchors, 0);
	assert_true(fabs(s->units_per_mm - 0.001 / (0.0254 / 0.45)) < 1e-12);
	for (int i = 0; i < s->suit.nnodes; i++)
		assert_true(s->suit.node_joint[i] >= 0 && s->suit.node_joint[i] < 31);
	rd_devspecs_free(&ds);

	/* a node list and anchors in metres, Y up, into cm and Z up */
	assert_int_equal(build(&c,
	                       "[device s]\nmatch = 1:2\nskeleton = " WEARER
	                       "\nunits = cm\nup = z\n"
	                       "nodes = Hips, Head ,LeftHand\nanchors = 1,2,3;-4,0.5,6\n",
	                       &err),
	                 0);
	assert_int_equal(rd_devices_prepare(&ds, &c.devices, &err), 0);
	s = ds.spec[0];
	assert_int_equal(s->suit.nnodes, 3);
	assert_string_equal(s->wearer.joints[s->suit.node_joint[0]].name, "Hips");
	assert_string_equal(s->wearer.joints[s->suit.node_joint[1]].name, "Head");
	assert_string_equal(s->wearer.joints[s->suit.node_joint[2]].name, "LeftHand");
	assert_int_equal(s->suit.nanchors, 2);
	/* (1, 2, 3) m Y up = (100, -300, 200) cm Z up */
	assert_true(fabs(s->suit.anchor[0][0] - 100) < 1e-9);
	assert_true(fabs(s->suit.anchor[0][1] + 300) < 1e-9);
	assert_true(fabs(s->suit.anchor[0][2] - 200) < 1e-9);
	assert_true(fabs(s->suit.anchor[1][1] + 600) < 1e-9);
	assert_true(fabs(s->units_per_mm - 0.1) < 1e-12);
	rd_devspecs_free(&ds);

	/* errors name the section */
	assert_int_equal(
	    build(&c, "[device s]\nmatch = 1:2\nskeleton = /nonexistent.bvh\nunits = m\n", &err),
	    0);
	assert_int_not_equal(rd_devices_prepare(&ds, &c.devices, &err), 0);
	assert_non_null(strstr(err.msg, "[device s] skeleton:"));
	assert_non_null(strstr(err.msg, "/nonexistent.bvh"));
	assert_int_equal(ds.n, 0);
	assert_int_equal(build(&c,
	                       "[device s]\nmatch = 1:2\nskeleton = " WEARER
	                       "\nunits = m\nnodes = Hips,Tail\n",
	                       &err),
	                 0);
	assert_int_not_equal(rd_devices_prepare(&ds, &c.devices, &err), 0);
	assert_non_null(strstr(err.msg, "[device s] nodes:"));
	assert_non_null(strstr(err.msg, "Tail"));
	assert_int_equal(
	    build(&c, "[device s]\nmatch = 1:2\nskeleton = " WEARER "\nunits = m\nanchors = 1,2\n",
	          &err),
	    0);
	assert_int_not_equal(rd_devices_prepare(&ds, &c.devices, &err), 0);
	assert_non_null(strstr(err.msg, "[device s] anchors:"));
}

/* ------------------------------------------------------------------ ring */

static void test_ring_basic(void **state)
{
	(void)state;
	rd_ring r;
	rt_err err;
	assert_int_not_equal(rd_ring_init(&r, 3, 8, &err), 0);
	assert_int_not_equal(rd_ring_init(&r, 0, 8, &err), 0);
	assert_int_not_equal(rd_ring_init(&r, 1u << 21, 8, &err), 0);
	assert_int_equal(rd_ring_init(&r, 4, sizeof(uint64_t), &err), 0);
	assert_int_equal(rd_ring_capacity(&r), 4);
	uint64_t v, out;
	assert_int_equal(rd_ring_pop(&r, &out), 0);
	/* many laps: the indices wrap around the slots */
	uint64_t next_in = 0, next_out = 0;
	for (int lap = 0; lap < 100; lap++) {
		int k = 1 + lap % 4;
		for (int i = 0; i < k; i++) {
			v = next_in++;
			assert_int_equal(rd_ring_push(&r, &v), 0);
		}
		assert_int_equal(rd_ring_count(&r), (uint32_t)k);
		for (int i = 0; i < k; i++) {
			assert_int_equal(rd_ring_pop(&r, &out), 1);
			assert_int_equal(out, next_out++);
		}
	}
	for (int i = 0; i < 4; i++) {
		v = 1000 + (uint64_t)i;
		assert_int_equal(rd_ring_push(&r, &v), 0);
	}
	v = 9;
	assert_int_equal(rd_ring_push(&r, &v), -1); /* full: refused, counted */
	assert_int_equal(rd_ring_push(&r, &v), -1);
	assert_int_equal(atomic_load(&r.full), 2);
	assert_int_equal(rd_ring_pop(&r, &out), 1);
	assert_int_equal(out, 1000);
	assert_int_equal(rd_ring_push(&r, &v), 0);
	rd_ring_reset(&r);
	assert_int_equal(rd_ring_count(&r), 0);
	rd_ring_free(&r);
}

#define STRESS_N 2000000
typedef struct stress {
	rd_ring r;
	uint64_t pushed, dropped;
} stress;

static void *producer(void *arg)
{
	stress *s = arg;
	for (uint64_t i = 0; i < STRESS_N; i++) {
		uint64_t e[4] = {i, ~i, i * 3, 42};
		if (rd_ring_push(&s->r, e) == 0)
			s->pushed++;
		else
			s->dropped++;
	}
	return NULL;
}

/* One producer, one consumer, no lock: every entry arrives whole, in
 * order, and pushed + refused = offered. */
static void test_ring_threads(void **state)
{
	(void)state;
	stress s;
	memset(&s, 0, sizeof s);
	rt_err err;
	assert_int_equal(rd_ring_init(&s.r, 64, 4 * sizeof(uint64_t), &err), 0);
	pthread_t th;
	assert_int_equal(pthread_create(&th, NULL, producer, &s), 0);
	uint64_t got = 0, last = 0;
	int first = 1, done = 0;
	while (!done) {
		uint64_t e[4];
		if (rd_ring_pop(&s.r, e)) {
			assert_int_equal(e[1], ~e[0]);
			assert_int_equal(e[2], e[0] * 3);
			assert_int_equal(e[3], 42);
			if (!first)
				assert_true(e[0] > last);
			first = 0;
			last = e[0];
			got++;
			if (e[0] == STRESS_N - 1)
				done = 1;
		} else if (last == STRESS_N - 1) {
			done = 1;
		} else {
			/* the last one may have been refused: stop once the
			 * producer is finished and the ring empty */
			if (pthread_tryjoin_np(th, NULL) == 0) {
				while (rd_ring_pop(&s.r, e))
					got++;
				assert_int_equal(got, s.pushed);
				assert_int_equal(s.pushed + s.dropped, STRESS_N);
				assert_int_equal(atomic_load(&s.r.full), s.dropped);
				rd_ring_free(&s.r);
				return;
			}
		}
	}
	pthread_join(th, NULL);
	uint64_t e[4];
	while (rd_ring_pop(&s.r, e))
		got++;
	assert_int_equal(got, s.pushed);
	assert_int_equal(s.pushed + s.dropped, STRESS_N);
	assert_int_equal(atomic_load(&s.r.full), s.dropped);
	rd_ring_free(&s.r);
}

/* ------------------------------------------------- the manager (fakes) */

#define MAXB 512
typedef struct rec {
	int opens, gones, batches, refuse;
	uint64_t session[8];
	uint64_t seq[MAXB];
	int n[MAXB], eof[MAXB];
	int64_t cap_ns[MAXB];
	rt_dist_meas m[MAXB][RT_HID_DIST_SLOTS * 2];
	rt_dist_meas big[RD_DEV_MAX_MEAS];
	int bign;
	char stream[64];
} rec;
static rec R;
static int token;

static void *s_open(void *ctx, const rd_devspec *sp, uint64_t session, rt_err *err)
{
	(void)ctx;
	if (R.refuse)
		return rt_err_set(err, RT_ERR_LIMIT, "max_streams (1) reached"), NULL;
	R.session[R.opens++ % 8] = session;
	snprintf(R.stream, sizeof R.stream, "%s", rd_device_stream(&sp->def));
	return &token;
}

static int s_dist(void *ctx, void *stream, uint64_t seq, int64_t capture_ns, int64_t rx_ns,
                  const rt_dist_meas *m, int n, int eof, rt_err *err)
{
	(void)ctx;
	(void)rx_ns;
	(void)err;
	assert_ptr_equal(stream, &token);
	int b = R.batches++ % MAXB;
	R.seq[b] = seq;
	R.n[b] = n;
	R.eof[b] = eof;
	R.cap_ns[b] = capture_ns;
	for (int i = 0; i < n && i < RT_HID_DIST_SLOTS * 2; i++)
		R.m[b][i] = m[i];
	memcpy(R.big, m, (size_t)n * sizeof *m);
	R.bign = n;
	return 0;
}

static void s_gone(void *ctx, void *stream)
{
	(void)ctx;
	assert_ptr_equal(stream, &token);
	R.gones++;
}

static int fb_opens, fb_closes, fb_fail, fb_async;
static rd_dev *fb_pending;

static int fb_open(rd_devices *m, rd_dev *dev, const rd_found *f, rt_err *err)
{
	(void)m;
	(void)f;
	if (fb_fail)
		return rt_err_set(err, RT_ERR_IO, "%s: Permission denied", f->path);
	dev->bdata = &fb_opens;
	fb_opens++;
	return 0;
}

static void fb_close(rd_devices *m, rd_dev *dev)
{
	fb_closes++;
	if (fb_async)
		fb_pending = dev; /* released later, as libusb's cancelled transfers */
	else
		rd_dev_closed(m, dev);
}

static void fb_scan(rd_devices *m);
static const rd_dev_backend fake_be = {
    .name = "fake", .scan = fb_scan, .open = fb_open, .close = fb_close};

static rd_devices M;

static void mgr_start(const char *cfg)
{
	static rd_config c;
	rt_err err;
	rd_devspecs ds;
	memset(&R, 0, sizeof R);
	fb_opens = fb_closes = fb_fail = fb_async = 0;
	assert_int_equal(build(&c, cfg, &err), 0);
	assert_int_equal(rd_devices_prepare(&ds, &c.devices, &err), 0);
	rd_devsink sink = {.open = s_open, .distances = s_dist, .gone = s_gone};
	assert_int_equal(rd_devices_init(&M, NULL, &sink, &ds, &err), 0);
	M.started = 1; /* scans run the fake backend only */
	M.be[0] = &fake_be;
	M.nbe = 1;
}

static void mgr_stop(void)
{
	rd_devices_free(&M);
}

static void plug(const char *id, const char *serial, uint16_t vid, uint16_t pid)
{
	rd_found f;
	memset(&f, 0, sizeof f);
	f.be = &fake_be;
	f.vid = vid;
	f.pid = pid;
	snprintf(f.serial, sizeof f.serial, "%s", serial);
	snprintf(f.path, sizeof f.path, "/dev/fake-%s", id);
	snprintf(f.id, sizeof f.id, "fake:%s", id);
	rd_devices_found(&M, &f);
}

/* The fake backend's devices: what its scans find. */
static const char *const *present_ids;
static const char *present_serial;

static void fb_scan(rd_devices *m)
{
	(void)m;
	for (int i = 0; present_ids && present_ids[i]; i++)
		plug(present_ids[i], present_serial, 0x1209, 0x7650);
}

/* A scan in which the listed devices (NULL-terminated ids) are present. */
static void scan_with(const char *const *ids, const char *serial)
{
	present_ids = ids;
	present_serial = serial;
	M.scan_pending = 1;
	rd_devices_run_pending(&M);
	present_ids = NULL;
}

static rd_dev *dev0(void)
{
	return M.dev[0];
}

static void feed(rd_dev *d, const rt_hid_input *in, int64_t rx)
{
	uint8_t b[RT_HID_REPORT_LEN];
	assert_int_equal(rt_hid_pack_input(in, b, NULL, 0), RT_HID_REPORT_LEN);
	rd_dev_input(&M, d, b, sizeof b, rx);
}

static void feed_dist(rd_dev *d, uint16_t seq, uint32_t t_us, int last, int64_t rx)
{
	rt_hid_input in;
	memset(&in, 0, sizeof in);
	in.id = RT_HID_ID_DIST;
	in.seq = seq;
	in.time_us = t_us;
	in.flags = last ? RT_HID_FLAG_LAST : 0;
	in.n = 1;
	in.dist[0] = (rt_hid_dist){.a = 0, .b = 1, .mm = 500, .conf = 255};
	feed(d, &in, rx);
}

/* count 12: malformed ("count") */
static void feed_garbage(rd_dev *d)
{
	uint8_t b[RT_HID_REPORT_LEN] = {RT_HID_ID_DIST, 1, 0, 0, 0, 0, 0, 0, 12};
	rd_dev_input(&M, d, b, sizeof b, 1);
}

static void test_connect_and_distances(void **state)
{
	(void)state;
	mgr_start("[device suit1]\nmatch = 1209:7650\nskeleton = " WEARER
	          "\nunits = cmu\nanchors = default\n");
	rd_dev *d = dev0();
	assert_int_equal(d->state, RD_DEV_IDLE);
	plug("x", "SN1", 0x1209, 0x7651); /* another product: not this section's */
	assert_int_equal(fb_opens, 0);
	cap_begin();
	plug("a", "SN1", 0x1209, 0x7650);
	const char *log = cap_end();
	assert_int_equal(d->state, RD_DEV_OPEN);
	assert_int_equal(R.opens, 1);
	assert_string_equal(R.stream, "suit1");
	assert_non_null(strstr(log, "device suit1 (1209:7650, serial SN1, /dev/fake-a): connected "
	                            "through fake: stream suit1"));
	plug("a", "SN1", 0x1209, 0x7650); /* the same one again: nothing */
	assert_int_equal(fb_opens, 1);

	const rt_suit *s = &d->spec->suit;
	double upm = d->spec->units_per_mm;
	rt_hid_input in;
	memset(&in, 0, sizeof in);
	in.id = RT_HID_ID_DIST;
	in.seq = 10;
	in.time_us = 1000;
	in.flags = RT_HID_FLAG_LAST;
	in.n = 5;
	in.dist[0] = (rt_hid_dist){.a = 0, .b = 1, .mm = 500, .conf = 255};
	in.dist[1] = (rt_hid_dist){.a = 2, .b = RT_HID_ANCHOR_BASE + 3, .mm = 2000, .conf = 128};
	in.dist[2] = (rt_hid_dist){.a = 3, .b = 4, .mm = 100, .conf = 0};  /* no measurement */
	in.dist[3] = (rt_hid_dist){.a = 20, .b = 1, .mm = 100, .conf = 9}; /* node 20 of 17 */
	in.dist[4] = (rt_hid_dist){
	    .a = 1, .b = RT_HID_ANCHOR_BASE + 5, .mm = 1, .conf = 9}; /* anchor 5 of 4 */
	cap_begin();
	feed(d, &in, 5000000);
	log = cap_end();
	assert_int_equal(R.batches, 1);
	assert_int_equal(R.n[0], 2);
	assert_int_equal(R.eof[0], 1);
	assert_int_equal(R.m[0][0].a, s->node_joint[0]);
	assert_int_equal(R.m[0][0].b, s->node_joint[1]);
	assert_true(fabs(R.m[0][0].d - 500 * upm) < 1e-12);
	assert_true(fabs(R.m[0][0].conf - 1.0) < 1e-12);
	assert_int_equal(R.m[0][1].a, s->node_joint[2]);
	assert_int_equal(R.m[0][1].b, RT_ANCHOR_NODE(3));
	assert_true(fabs(R.m[0][1].d - 2000 * upm) < 1e-12);
	assert_true(fabs(R.m[0][1].conf - 128 / 255.0) < 1e-12);
	assert_int_equal(d->c.unmapped, 2);
	assert_int_equal(d->c.frames, 1);
	assert_int_equal(d->c.measurements, 2);
	assert_int_equal(count_lines(log, "is not in its configuration"), 1); /* warned once */
	assert_non_null(strstr(log, "node 20 is not in its configuration (17 nodes, 4 anchors)"));

	/* a frame over two reports: one sequence, end of frame on the last */
	feed_dist(d, 11, 2000, 0, 6000000);
	feed_dist(d, 11, 2000, 1, 6000000);
	assert_int_equal(R.seq[1], R.seq[2]);
	assert_int_equal(R.seq[1], R.seq[0] + 1);
	assert_int_equal(R.eof[1], 0);
	assert_int_equal(R.eof[2], 1);
	assert_int_equal(d->c.frames, 2);
	assert_int_equal(d->c.reports_dist, 3);
	mgr_stop();
}

static void test_sequence_and_clock(void **state)
{
	(void)state;
	mgr_start(suit_cfg);
	rd_dev *d = dev0();
	plug("a", "", 0x1209, 0x7650);
	/* the 16-bit sequence wraps; a step back (a device that restarted
	 * counting) still goes forward */
	static const uint16_t seqs[] = {65534, 65535, 0, 1, 1, 7, 3};
	static const int64_t want[] = {0, 1, 2, 3, 3, 9, 10};
	/* the device clock: microseconds, wrapping at 2^32; receive times
	 * are the device time plus 1 s plus a delay of 0..3 ms */
	uint32_t t0 = 0xFFFFFF00u - 100000u;
	for (int i = 0; i < 7; i++) {
		uint32_t t = t0 + (uint32_t)i * 50000u; /* crosses 2^32 */
		int64_t dev_ns = ((int64_t)t0 + (int64_t)i * 50000) * 1000;
		int64_t delay = i == 2 ? 0 : 1000000 + 500000 * (i % 3);
		feed_dist(d, seqs[i], t, 1, dev_ns + 1000000000LL + delay);
	}
	for (int i = 0; i < 7; i++)
		assert_int_equal((int64_t)(R.seq[i] - R.seq[0]), want[i]);
	/* from the least-delayed report on, capture = device time + 1 s */
	for (int i = 2; i < 7; i++) {
		int64_t dev_ns = ((int64_t)t0 + (int64_t)i * 50000) * 1000;
		assert_int_equal(R.cap_ns[i], dev_ns + 1000000000LL);
	}
	/* and before it, no later than the receive time */
	assert_true(R.cap_ns[0] <= (int64_t)t0 * 1000 + 1000000000LL + 1000000);
	/* a clock that jumps by more than a second starts over */
	feed_dist(d, 20, 5, 1, 99000000000LL);
	assert_int_equal(R.cap_ns[7], 99000000000LL);
	mgr_stop();
}

static void test_positions(void **state)
{
	(void)state;
	mgr_start(suit_cfg);
	rd_dev *d = dev0();
	plug("a", "", 0x1209, 0x7650);
	const rt_suit *s = &d->spec->suit;
	double upm = d->spec->units_per_mm;
	rt_hid_input in;
	memset(&in, 0, sizeof in);
	in.id = RT_HID_ID_POS;
	in.seq = 9;
	in.n = 2;
	in.pos[0] = (rt_hid_pos){.node = 0, .x = 0, .y = 0, .z = 0};
	in.pos[1] = (rt_hid_pos){.node = 1, .x = 300, .y = 400, .z = 0};
	feed(d, &in, 1000);
	assert_int_equal(R.batches, 0); /* not the last report of its frame */
	in.n = 2;
	in.flags = RT_HID_FLAG_LAST;
	in.pos[0] = (rt_hid_pos){.node = 2, .x = 0, .y = 0, .z = 1200};
	in.pos[1] = (rt_hid_pos){.node = 40, .x = 1, .y = 1, .z = 1}; /* not in the layout */
	feed(d, &in, 2000);
	assert_int_equal(R.batches, 1);
	assert_int_equal(R.eof[0], 1);
	assert_int_equal(R.bign, 3);
	double want[3] = {500, 1200, 1300}; /* pairs (0,1), (0,2), (1,2) */
	int pa[3] = {0, 0, 1}, pb[3] = {1, 2, 2};
	for (int k = 0; k < 3; k++) {
		assert_int_equal(R.big[k].a, s->node_joint[pa[k]]);
		assert_int_equal(R.big[k].b, s->node_joint[pb[k]]);
		assert_true(fabs(R.big[k].d - want[k] * upm) < 1e-9);
		assert_true(R.big[k].conf == 1);
	}
	assert_int_equal(d->c.unmapped, 1);
	assert_int_equal(d->c.reports_pos, 2);
	/* a frame whose last report was lost ends when the next begins */
	in.flags = 0;
	in.seq = 10;
	in.n = 1;
	in.pos[0] = (rt_hid_pos){.node = 3, .x = 0, .y = 0, .z = 0};
	feed(d, &in, 3000);
	in.seq = 11;
	in.pos[0] = (rt_hid_pos){.node = 4, .x = 0, .y = 0, .z = 0};
	feed(d, &in, 4000);
	assert_int_equal(R.batches, 2);
	assert_int_equal(R.n[1], 0); /* one node: no pair */
	assert_int_equal(R.seq[1], R.seq[0] + 1);
	/* all 17 nodes of one frame: 136 pairs */
	for (int k = 0; k < 17; k += 7) {
		memset(&in, 0, sizeof in);
		in.id = RT_HID_ID_POS;
		in.seq = 12;
		for (int j = k; j < k + 7 && j < 17; j++)
			in.pos[in.n++] = (rt_hid_pos){.node = (uint8_t)j, .x = (int16_t)(j * 10)};
		in.flags = k + 7 >= 17 ? RT_HID_FLAG_LAST : 0;
		feed(d, &in, 5000);
	}
	assert_int_equal(R.bign, 136);
	mgr_stop();
}

static void test_garbage_run(void **state)
{
	(void)state;
	mgr_start(suit_cfg);
	rd_dev *d = dev0();
	plug("a", "SN1", 0x1209, 0x7650);
	for (int i = 0; i < 7; i++)
		feed_garbage(d);
	feed_dist(d, 1, 1, 1, 10);
	for (int i = 0; i < 7; i++)
		feed_garbage(d); /* 7 again: the good report reset the run */
	assert_int_equal(d->state, RD_DEV_OPEN);
	assert_int_equal(d->c.malformed, 14);
	assert_int_equal(d->c.bad[-RT_HID_BAD_COUNT], 14);
	cap_begin();
	feed_garbage(d); /* the 8th in a row */
	const char *log = cap_end();
	assert_int_equal(d->state, RD_DEV_IDLE);
	assert_int_equal(R.gones, 1);
	assert_int_equal(fb_closes, 1);
	assert_int_equal(d->c.banned, 1);
	assert_int_equal(count_lines(log, "\n"), 1);
	assert_non_null(strstr(log,
	                       "warning: device suit1 (1209:7650, serial SN1, /dev/fake-a): "
	                       "dropped: 8 malformed reports in a row (the last: report 0x01: "
	                       "count 12 > 11 slots); ignored until it is unplugged and plugged "
	                       "in again"));
	/* reports still queued from it are ignored */
	feed_garbage(d);
	assert_int_equal(d->c.malformed, 15);

	/* still plugged in: every scan skips it */
	const char *present[] = {"a", NULL};
	scan_with(present, "SN1");
	scan_with(present, "SN1");
	assert_int_equal(fb_opens, 1);
	assert_int_equal(d->state, RD_DEV_IDLE);
	char *st = rd_devices_text(&M, 0);
	assert_non_null(strstr(st, "dropped until unplugged"));
	assert_non_null(strstr(st, "/dev/fake-a: 8 malformed reports in a row"));
	free(st);
	st = rd_devices_text(&M, 1);
	assert_non_null(strstr(st, "devices.banned 1\n"));
	assert_non_null(strstr(st, "device.suit1.dropped 1\n"));
	assert_non_null(strstr(st, "device.suit1.bad.count 15\n"));
	assert_non_null(strstr(st, "device.suit1.connected 0\n"));
	free(st);
	/* unplugged: a scan without it forgets the ban */
	cap_begin();
	scan_with(NULL, NULL);
	log = cap_end();
	assert_non_null(strstr(log, "device at /dev/fake-a unplugged: it was dropped"));
	/* plugged in again: used again, a new session */
	plug("a", "SN1", 0x1209, 0x7650);
	assert_int_equal(d->state, RD_DEV_OPEN);
	assert_int_equal(R.opens, 2);
	assert_true(R.session[1] != R.session[0]);
	assert_int_equal(d->bad_run, 0);
	feed_dist(d, 1, 1, 1, 10);
	assert_int_equal(R.batches, 2);
	mgr_stop();
}

static void test_garbage_window(void **state)
{
	(void)state;
	mgr_start(suit_cfg);
	rd_dev *d = dev0();
	plug("a", "", 0x1209, 0x7650);
	/* one report in 9 malformed: 28 in any 256, never dropped */
	for (int i = 0; i < 3000; i++) {
		if (i % 9 == 0)
			feed_garbage(d);
		else
			feed_dist(d, (uint16_t)i, (uint32_t)i, 1, i);
	}
	assert_int_equal(d->state, RD_DEV_OPEN);
	/* one in 8: the 32nd malformed of the last 256 drops it */
	int i = 0;
	cap_begin();
	while (d->state == RD_DEV_OPEN && i < 3000) {
		if (i % 8 == 0)
			feed_garbage(d);
		else
			feed_dist(d, (uint16_t)i, (uint32_t)i, 1, i);
		i++;
	}
	const char *log = cap_end();
	assert_int_equal(d->state, RD_DEV_IDLE);
	assert_true(i <= 256 + 8);
	assert_non_null(strstr(log, "dropped: 32 of its last 256 reports malformed"));
	mgr_stop();
}

static void test_garbage_sizes(void **state)
{
	(void)state;
	mgr_start(suit_cfg);
	rd_dev *d = dev0();
	plug("a", "", 0x1209, 0x7650);
	uint8_t b[RT_HID_REPORT_LEN];
	rt_hid_input in;
	memset(&in, 0, sizeof in);
	in.id = RT_HID_ID_DIST;
	assert_int_equal(rt_hid_pack_input(&in, b, NULL, 0), RT_HID_REPORT_LEN);
	for (int k = 0; k < 4; k++)
		rd_dev_input(&M, d, b, 20, 1); /* short */
	assert_int_equal(d->c.bad[-RT_HID_SHORT], 4);
	cap_begin();
	for (int k = 0; k < 4; k++)
		rd_dev_input(&M, d, b, 200, 1); /* oversized: only 64 bytes came along */
	const char *log = cap_end();
	assert_int_equal(d->c.bad[-RT_HID_OVERSIZED], 4);
	assert_int_equal(d->state, RD_DEV_IDLE);
	assert_non_null(strstr(log, "(the last: oversized: 200 bytes (a report is exactly 64))"));
	mgr_stop();
}

static void test_unplug_reconnect(void **state)
{
	(void)state;
	mgr_start(suit_cfg);
	rd_dev *d = dev0();
	plug("a", "", 0x1209, 0x7650);
	feed_dist(d, 1, 1, 1, 10);
	fb_async = 1; /* the backend takes a while to release it */
	cap_begin();
	rd_dev_lost(&M, d, "unplugged");
	const char *log = cap_end();
	assert_non_null(strstr(log,
	                       "device suit1 (1209:7650, serial (none), /dev/fake-a): "
	                       "disconnected (unplugged); stream suit1 keeps its subscribers"));
	assert_int_equal(d->state, RD_DEV_CLOSING);
	assert_int_equal(R.gones, 1);
	plug("b", "", 0x1209, 0x7650); /* the section is busy closing */
	assert_int_equal(fb_opens, 1);
	rd_dev_lost(&M, d, "twice"); /* no effect */
	assert_int_equal(R.gones, 1);
	rd_dev_closed(&M, fb_pending);
	assert_int_equal(d->state, RD_DEV_IDLE);
	assert_int_equal(M.scan_pending, 1);
	fb_async = 0;
	plug("a", "", 0x1209, 0x7650); /* back */
	assert_int_equal(d->state, RD_DEV_OPEN);
	assert_int_equal(R.opens, 2);
	assert_int_equal(d->c.connects, 2);
	assert_int_equal(d->c.disconnects, 1);
	/* its sequence and clock start over */
	feed_dist(d, 1, 1, 1, 10);
	assert_int_equal(R.seq[1], R.seq[0]);
	mgr_stop();
}

static void test_open_failures(void **state)
{
	(void)state;
	mgr_start(suit_cfg);
	rd_dev *d = dev0();
	fb_fail = 1;
	cap_begin();
	plug("a", "", 0x1209, 0x7650);
	plug("a", "", 0x1209, 0x7650);
	const char *log = cap_end();
	assert_int_equal(d->c.open_failures, 2);
	assert_int_equal(count_lines(log, "cannot open it"), 1); /* logged once */
	assert_non_null(strstr(log,
	                       "warning: device suit1 (1209:7650, serial (none), /dev/fake-a): "
	                       "cannot open it: /dev/fake-a: Permission denied"));
	fb_fail = 0;
	plug("a", "", 0x1209, 0x7650);
	assert_int_equal(d->state, RD_DEV_OPEN);
	/* a stream the daemon refuses (max_streams): closed, logged once */
	rd_dev_lost(&M, d, "gone");
	R.refuse = 1;
	cap_begin();
	plug("a", "", 0x1209, 0x7650);
	plug("a", "", 0x1209, 0x7650);
	log = cap_end();
	assert_int_equal(d->state, RD_DEV_IDLE);
	assert_int_equal(count_lines(log, "its stream was refused: max_streams (1) reached"), 1);
	mgr_stop();
}

static void test_identification(void **state)
{
	(void)state;
	mgr_start("[device suit1]\nmatch = 1209:7650\nskeleton = " WEARER
	          "\nunits = cmu\nnodes = Hips,Head,LeftHand\n");
	rd_dev *d = dev0();
	plug("a", "", 0x1209, 0x7650);
	rt_hid_ident id = {
	    .version = 1, .kind = RT_HID_KIND_SUIT, .nodes = 17, .anchors = 4, .max_rate_hz = 100};
	snprintf(id.model, sizeof id.model, "Test Suit");
	uint8_t b[RT_HID_REPORT_LEN];
	assert_int_equal(rt_hid_pack_ident(&id, b, NULL, 0), RT_HID_REPORT_LEN);
	cap_begin();
	rd_dev_identified(&M, d, b, RT_HID_REPORT_LEN, NULL);
	const char *log = cap_end();
	assert_int_equal(d->ident_state, 1);
	assert_string_equal(d->ident.model, "Test Suit");
	assert_non_null(strstr(log, "device suit1: model \"Test Suit\", protocol 1, distance suit, "
	                            "17 nodes, 4 anchors, up to 100 Hz"));
	assert_non_null(strstr(log, "it has 17 nodes, [device suit1] maps 3: nodes 3..16 are "
	                            "skipped"));
	assert_non_null(strstr(log, "it ranges to 4 anchors, [device suit1] places 0"));
	char *st = rd_devices_text(&M, 0);
	assert_non_null(strstr(st, "model \"Test Suit\", protocol 1, suit"));
	free(st);

	rd_dev_lost(&M, d, "gone");
	plug("a", "", 0x1209, 0x7650);
	b[7] = 1; /* malformed */
	cap_begin();
	rd_dev_identified(&M, d, b, RT_HID_REPORT_LEN, NULL);
	log = cap_end();
	assert_int_equal(d->ident_state, -1);
	assert_int_equal(d->state, RD_DEV_OPEN); /* used all the same */
	assert_non_null(strstr(log, "identification malformed (identification: reserved byte 7"));
	cap_begin();
	rd_dev_identified(&M, d, NULL, -1, "ioctl (GFEATURE): Broken pipe");
	log = cap_end();
	assert_non_null(strstr(log, "no identification (feature report 0x03: ioctl (GFEATURE): "
	                            "Broken pipe); used all the same"));
	assert_int_equal(d->state, RD_DEV_OPEN);
	mgr_stop();
}

static void test_matching(void **state)
{
	(void)state;
	mgr_start("[device one]\nmatch = 1209:7650\nskeleton = " WEARER "\nunits = cmu\n"
	          "[device two]\nmatch = 1209:7650\nskeleton = " WEARER "\nunits = cmu\n"
	          "[device only]\nmatch = 1209:7650\nserial = SN9\nskeleton = " WEARER
	          "\nunits = cmu\n");
	plug("a", "SN1", 0x1209, 0x7650);
	plug("b", "SN2", 0x1209, 0x7650);
	assert_int_equal(M.dev[0]->state, RD_DEV_OPEN);
	assert_string_equal(M.dev[0]->serial, "SN1");
	assert_int_equal(M.dev[1]->state, RD_DEV_OPEN);
	assert_string_equal(M.dev[1]->serial, "SN2");
	assert_int_equal(M.dev[2]->state, RD_DEV_IDLE);
	cap_begin();
	plug("c", "SN3", 0x1209, 0x7650);
	plug("c", "SN3", 0x1209, 0x7650);
	const char *log = cap_end();
	assert_int_equal(count_lines(log, "another matching device"), 1);
	assert_non_null(strstr(log, "another matching device (1209:7650, serial SN3, /dev/fake-c) "
	                            "ignored: one device per section"));
	plug("d", "SN9", 0x1209, 0x7650);
	assert_int_equal(M.dev[2]->state, RD_DEV_OPEN);
	assert_string_equal(M.dev[2]->serial, "SN9");
	/* one goes: the waiting one takes its section at the next scan */
	rd_dev_lost(&M, M.dev[0], "unplugged");
	plug("c", "SN3", 0x1209, 0x7650);
	assert_int_equal(M.dev[0]->state, RD_DEV_OPEN);
	assert_string_equal(M.dev[0]->serial, "SN3");
	mgr_stop();
}

static void test_reload(void **state)
{
	(void)state;
	mgr_start("[device a]\nmatch = 1209:7650\nskeleton = " WEARER "\nunits = cmu\n"
	          "[device b]\nmatch = 1209:7651\nskeleton = " WEARER "\nunits = cmu\n");
	plug("x", "", 0x1209, 0x7650);
	plug("y", "", 0x1209, 0x7651);
	rd_dev *a = M.dev[0], *b = M.dev[1];
	uint64_t sa = a->session;
	static rd_config c;
	rt_err err;
	rd_devspecs ds;
	/* a unchanged, b with anchors now, c new */
	assert_int_equal(build(&c,
	                       "[device b]\nmatch = 1209:7651\nskeleton = " WEARER
	                       "\nunits = cmu\nanchors = default\n"
	                       "[device a]\nmatch = 1209:7650\nskeleton = " WEARER "\nunits = cmu\n"
	                       "[device c]\nmatch = 1209:7652\nskeleton = " WEARER
	                       "\nunits = cmu\n",
	                       &err),
	                 0);
	assert_int_equal(rd_devices_prepare(&ds, &c.devices, &err), 0);
	fb_async = 1;
	rd_devices_apply(&M, &ds);
	assert_int_equal(M.ndev, 3);
	assert_ptr_equal(M.dev[1], a); /* kept, still open, same session */
	assert_int_equal(a->state, RD_DEV_OPEN);
	assert_int_equal(a->session, sa);
	assert_int_equal(R.gones, 1); /* b's old section closed */
	assert_int_equal(M.nzombie, 1);
	assert_ptr_equal(M.zombie[0], b);
	assert_int_equal(M.dev[0]->state, RD_DEV_IDLE);
	assert_int_equal(M.dev[0]->spec->suit.nanchors, 4);
	/* the zombie finishes closing and is freed; the new b takes the device */
	rd_dev_closed(&M, fb_pending);
	assert_int_equal(M.nzombie, 0);
	fb_async = 0;
	plug("y", "", 0x1209, 0x7651);
	assert_int_equal(M.dev[0]->state, RD_DEV_OPEN);
	/* a section removed while open */
	assert_int_equal(
	    build(&c, "[device c]\nmatch = 1209:7652\nskeleton = " WEARER "\nunits = cmu\n", &err),
	    0);
	assert_int_equal(rd_devices_prepare(&ds, &c.devices, &err), 0);
	rd_devices_apply(&M, &ds);
	assert_int_equal(M.ndev, 1);
	assert_int_equal(M.nzombie, 0); /* closed at once by this backend */
	assert_int_equal(R.gones, 3);
	mgr_stop();
}

static void test_status_text(void **state)
{
	(void)state;
	mgr_start(suit_cfg);
	char *st = rd_devices_text(&M, 0);
	assert_non_null(strstr(st, "devices: 1 configured"));
	assert_non_null(strstr(st, "suit1: match 1209:7650 -> stream suit1; 17 nodes, 0 anchors"));
	assert_non_null(strstr(st, "not connected"));
	free(st);
	plug("a", "Z1", 0x1209, 0x7650);
	feed_dist(dev0(), 1, 1, 1, 10);
	st = rd_devices_text(&M, 0);
	assert_non_null(strstr(st, "open: /dev/fake-a through fake, serial Z1"));
	assert_non_null(strstr(st, "reports 1 (distances 1, positions 0), frames 1"));
	free(st);
	st = rd_devices_text(&M, 1);
	assert_non_null(strstr(st, "device.suit1.connected 1\n"));
	assert_non_null(strstr(st, "device.suit1.frames 1\n"));
	assert_non_null(strstr(st, "device.suit1.state open\n"));
	assert_non_null(strstr(st, "device.suit1.path /dev/fake-a\n"));
	assert_non_null(strstr(st, "device.suit1.backend fake\n"));
	free(st);
	mgr_stop();
}

static int teardown_all(void **state)
{
	(void)state;
	if (tmpdir[0]) {
		char cmd[128];
		snprintf(cmd, sizeof cmd, "rm -rf %s", tmpdir);
		if (system(cmd)) {
		}
	}
	return 0;
}

int main(void)
{
	rd_log_init(RD_LOG_INFO);
	const struct CMUnitTest tests[] = {
	    cmocka_unit_test(test_config_keys),
	    cmocka_unit_test(test_config_errors),
	    cmocka_unit_test(test_prepare),
	    cmocka_unit_test(test_ring_basic),
	    cmocka_unit_test(test_ring_threads),
	    cmocka_unit_test(test_connect_and_distances),
	    cmocka_unit_test(test_sequence_and_clock),
	    cmocka_unit_test(test_positions),
	    cmocka_unit_test(test_garbage_run),
	    cmocka_unit_test(test_garbage_window),
	    cmocka_unit_test(test_garbage_sizes),
	    cmocka_unit_test(test_unplug_reconnect),
	    cmocka_unit_test(test_open_failures),
	    cmocka_unit_test(test_identification),
	    cmocka_unit_test(test_matching),
	    cmocka_unit_test(test_reload),
	    cmocka_unit_test(test_status_text),
	};
	return cmocka_run_group_tests(tests, NULL, teardown_all);
}
