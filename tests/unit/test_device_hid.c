/* The hidraw backend (daemon/inputs/devices/rd_hid.c) end to end on this host, which has
 * no hidraw device: hidapi's functions are emulated here (the executable's
 * definitions take the place of libhidapi-hidraw's), so the backend runs
 * for real — enumeration, open, its reader thread, identification, the
 * lock-free ring and the shared eventfd into a real event loop (rd_loop),
 * periodic rescans, close and join — and the test plays a device:
 *
 *   1. plugged in: found, opened, identified; 40 frames of two reports
 *      each reach the sink, one frame per last report
 *   2. it turns to garbage (count 12): after 8 in a row it is dropped with
 *      one warning naming it, its reader stops, the stream is told
 *   3. still plugged in: rescans leave it alone
 *   4. unplugged, plugged in again: used again (a new session); an
 *      oversized report (100 bytes, read whole) is counted, not fatal
 *   5. unplugged mid-stream (the read fails as hidraw's POLLHUP does): the
 *      stream is told, the reader is joined; plugged in again: reconnected
 *
 * The real kernel path (uhid, USB gadgets) is tests/vm.
 */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <fcntl.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include <wchar.h>

#include <hidapi.h>

#include "rd_config.h"
#include "rd_device.h"
#include "rd_log.h"
#include "rd_loop.h"
#include "rt_solver.h"

#define WEARER    RT_TEST_DATA "/cmu-mb_13_29-short.bvh"
#define FAKE_PATH "/dev/hidraw-fake0"

/* ------------------------------------------------------ emulated hidapi */

struct hid_device_ {
	int gen;
};

#define QMAX 1024
static struct {
	pthread_mutex_t mu;
	int present, unplugged, gen;
	int opens, closes, feature_gets;
	uint8_t q[QMAX][128];
	int qlen[QMAX];
	int qhead, qtail;
} F = {.mu = PTHREAD_MUTEX_INITIALIZER};

static void queue(const uint8_t *b, int len)
{
	pthread_mutex_lock(&F.mu);
	memcpy(F.q[F.qtail % QMAX], b, (size_t)(len < 128 ? len : 128));
	F.qlen[F.qtail % QMAX] = len;
	F.qtail++;
	pthread_mutex_unlock(&F.mu);
}

int HID_API_EXPORT hid_init(void)
{
	return 0;
}
int HID_API_EXPORT hid_exit(void)
{
	return 0;
}

struct hid_device_info HID_API_EXPORT *hid_enumerate(unsigned short vid, unsigned short pid)
{
	pthread_mutex_lock(&F.mu);
	int present = F.present;
	pthread_mutex_unlock(&F.mu);
	if (!present || vid != 0x1209 || pid != 0x7650)
		return NULL;
	struct hid_device_info *d = calloc(1, sizeof *d);
	d->path = strdup(FAKE_PATH);
	d->vendor_id = vid;
	d->product_id = pid;
	d->serial_number = wcsdup(L"FAKE-1");
	d->interface_number = -1;
	return d;
}

void HID_API_EXPORT hid_free_enumeration(struct hid_device_info *d)
{
	while (d) {
		struct hid_device_info *n = d->next;
		free(d->path);
		free(d->serial_number);
		free(d);
		d = n;
	}
}

hid_device *HID_API_EXPORT hid_open_path(const char *path)
{
	pthread_mutex_lock(&F.mu);
	hid_device *h = NULL;
	if (F.present && !strcmp(path, FAKE_PATH)) {
		h = calloc(1, sizeof *h);
		h->gen = F.gen;
		F.opens++;
		F.unplugged = 0;
	}
	pthread_mutex_unlock(&F.mu);
	return h;
}

void HID_API_EXPORT hid_close(hid_device *h)
{
	pthread_mutex_lock(&F.mu);
	F.closes++;
	pthread_mutex_unlock(&F.mu);
	free(h);
}

int HID_API_EXPORT hid_get_feature_report(hid_device *h, unsigned char *data, size_t len)
{
	(void)h;
	pthread_mutex_lock(&F.mu);
	F.feature_gets++;
	pthread_mutex_unlock(&F.mu);
	if (len < RT_HID_REPORT_LEN || data[0] != RT_HID_ID_IDENT)
		return -1;
	rt_hid_ident id = {.version = 1, .kind = RT_HID_KIND_SUIT, .nodes = 17, .max_rate_hz = 60};
	snprintf(id.model, sizeof id.model, "emulated suit");
	return rt_hid_pack_ident(&id, data, NULL, 0);
}

int HID_API_EXPORT hid_send_feature_report(hid_device *h, const unsigned char *data, size_t len)
{
	(void)h;
	(void)data;
	return (int)len;
}

int HID_API_EXPORT hid_read_timeout(hid_device *h, unsigned char *data, size_t len, int ms)
{
	pthread_mutex_lock(&F.mu);
	if (F.unplugged || h->gen != F.gen) {
		pthread_mutex_unlock(&F.mu);
		return -1; /* hidraw's POLLHUP: hidapi returns -1, error "Success" */
	}
	if (F.qhead < F.qtail) {
		int i = F.qhead++ % QMAX;
		int n = F.qlen[i] < (int)len ? F.qlen[i] : (int)len;
		memcpy(data, F.q[i], (size_t)n);
		pthread_mutex_unlock(&F.mu);
		return n;
	}
	pthread_mutex_unlock(&F.mu);
	struct timespec ts = {0, (ms < 2 ? ms : 2) * 1000000L};
	nanosleep(&ts, NULL);
	return 0;
}

const wchar_t *HID_API_EXPORT hid_error(hid_device *h)
{
	return h ? L"Success" : L"No such device";
}

/* ------------------------------------------------------------ the sink */

static struct {
	int opens, gones, frames, batches;
	uint64_t session[8];
} R;
static int token;

static void *s_open(void *ctx, const rd_devspec *sp, uint64_t session, rt_err *err)
{
	(void)ctx;
	(void)sp;
	(void)err;
	R.session[R.opens++ % 8] = session;
	return &token;
}

static int s_dist(void *ctx, void *stream, uint64_t seq, int64_t capture_ns, int64_t rx_ns,
                  const rt_dist_meas *m, int n, int eof, rt_err *err)
{
	(void)ctx;
	(void)seq;
	(void)capture_ns;
	(void)rx_ns;
	(void)m;
	(void)err;
	assert_ptr_equal(stream, &token);
	assert_int_equal(n, eof ? 2 : 11);
	R.batches++;
	R.frames += eof;
	return 0;
}

static void s_gone(void *ctx, void *stream)
{
	(void)ctx;
	assert_ptr_equal(stream, &token);
	R.gones++;
}

/* ------------------------------------------------------------ scenario */

static rd_loop L;
static rd_devices M;
static int phase, failed;
static int64_t phase_ns, t0;
static uint16_t seq;

static void frames(int n)
{
	for (int f = 0; f < n; f++, seq++) {
		for (int part = 0; part < 2; part++) {
			rt_hid_input in;
			memset(&in, 0, sizeof in);
			in.id = RT_HID_ID_DIST;
			in.seq = seq;
			in.time_us = (uint32_t)seq * 16667u;
			in.flags = part ? RT_HID_FLAG_LAST : 0;
			in.n = part ? 2 : 11;
			for (int k = 0; k < in.n; k++)
				in.dist[k] = (rt_hid_dist){.a = (uint8_t)k,
				                           .b = (uint8_t)(k + 1),
				                           .mm = (uint16_t)(300 + k),
				                           .conf = 200};
			uint8_t b[RT_HID_REPORT_LEN];
			assert_int_equal(rt_hid_pack_input(&in, b, NULL, 0), RT_HID_REPORT_LEN);
			queue(b, sizeof b);
		}
	}
}

static void next_phase(void)
{
	phase++;
	phase_ns = rt_now_ns();
}

static void set_present(int present, int unplug)
{
	pthread_mutex_lock(&F.mu);
	F.present = present;
	if (unplug) {
		F.unplugged = 1;
		F.gen++;
		F.qhead = F.qtail; /* what it had not sent is gone with it */
	}
	pthread_mutex_unlock(&F.mu);
}

/* Every 10 ms: check the phase's goal, then set up the next. */
static void on_timer(void *ctx, int fd, uint32_t events)
{
	(void)ctx;
	(void)events;
	uint64_t x;
	if (read(fd, &x, sizeof x) < 0) {
	}
	int64_t now = rt_now_ns();
	rd_devices_tick(&M, now);
	rd_dev *d = M.dev[0];
	if (now - t0 > 30LL * 1000000000) {
		fprintf(stderr, "test_device_hid: timed out in phase %d\n", phase);
		failed = 1;
		rd_loop_stop(&L);
		return;
	}
	switch (phase) {
	case 0: /* plugged in, identified: 40 frames */
		if (d->state == RD_DEV_OPEN && d->ident_state == 1) {
			frames(40);
			next_phase();
		}
		break;
	case 1:
		if (R.frames == 40) {
			uint8_t g[RT_HID_REPORT_LEN] = {RT_HID_ID_DIST, 0, 0, 0, 0, 0, 0, 0, 12};
			for (int i = 0; i < 8; i++)
				queue(g, sizeof g);
			next_phase();
		}
		break;
	case 2: /* dropped */
		if (d->state == RD_DEV_IDLE && R.gones == 1)
			next_phase();
		break;
	case 3: /* still plugged in: rescans keep away from it for 300 ms */
		M.scan_pending = 1;
		if (now - phase_ns > 300000000LL) {
			if (d->state != RD_DEV_IDLE || F.opens != 1) {
				fprintf(stderr,
				        "a dropped device was opened again while plugged in\n");
				failed = 1;
			}
			set_present(0, 1);
			M.scan_pending = 1;
			next_phase();
		}
		break;
	case 4: /* unplugged (a scan without it), plugged in again */
		set_present(1, 0);
		M.scan_pending = 1;
		next_phase();
		break;
	case 5:
		if (d->state == RD_DEV_OPEN && R.opens == 2) {
			uint8_t big[100] = {RT_HID_ID_DIST};
			queue(big, sizeof big); /* read whole: oversized */
			frames(10);
			next_phase();
		}
		break;
	case 6:
		if (R.frames == 50) {
			set_present(0, 1); /* pulled out mid-stream */
			next_phase();
		}
		break;
	case 7:
		if (d->state == RD_DEV_IDLE && R.gones == 2) {
			set_present(1, 0);
			M.scan_pending = 1;
			next_phase();
		}
		break;
	case 8:
		if (d->state == RD_DEV_OPEN && R.opens == 3) {
			frames(5);
			next_phase();
		}
		break;
	case 9:
		if (R.frames == 55)
			rd_loop_stop(&L);
		break;
	}
}

static int cap_fd = -1, saved_fd = -1;
static char logbuf[1 << 16];

static void test_hidraw_backend(void **state)
{
	(void)state;
	char dir[] = "/tmp/test_device_hid.XXXXXX";
	assert_non_null(mkdtemp(dir));
	char path[128];
	snprintf(path, sizeof path, "%s/d.conf", dir);
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs("[devices]\nrescan_ms = 100\n[device suit1]\nmatch = 1209:7650\nskeleton = " WEARER
	      "\nunits = cmu\n",
	      f);
	fclose(f);
	static rd_config c;
	rd_cli cli;
	rd_cli_init(&cli);
	cli.config = path;
	rt_err err;
	assert_int_equal(rd_config_build(&c, &cli, &err), 0);
	rd_devspecs ds;
	assert_int_equal(rd_devices_prepare(&ds, &c.devices, &err), 0);
	assert_int_equal(rd_loop_init(&L, NULL, NULL, &err), 0);
	int tfd = rd_loop_timer(&L, 10, on_timer, NULL, &err);
	assert_true(tfd >= 0);

	snprintf(path, sizeof path, "%s/log", dir);
	fflush(stderr);
	cap_fd = open(path, O_RDWR | O_CREAT | O_TRUNC, 0600);
	saved_fd = dup(2);
	dup2(cap_fd, 2);

	F.present = 1;
	t0 = rt_now_ns();
	rd_devsink sink = {.open = s_open, .distances = s_dist, .gone = s_gone};
	int rc = rd_devices_init(&M, &L, &sink, &ds, &err);
	if (rc == 0)
		rd_loop_run(&L, NULL, NULL);
	rd_dev *d = M.dev[0];
	rd_devctr ctr = d->c;
	int hid_on = M.hid_on;
	rd_devices_free(&M); /* stops and joins the reader */

	fflush(stderr);
	dup2(saved_fd, 2);
	close(saved_fd);
	lseek(cap_fd, 0, SEEK_SET);
	ssize_t n = read(cap_fd, logbuf, sizeof logbuf - 1);
	logbuf[n > 0 ? n : 0] = 0;
	close(cap_fd);
	fputs(logbuf, stderr);
	close(tfd);
	rd_loop_free(&L);
	snprintf(path, sizeof path, "rm -rf %s", dir);
	if (system(path)) {
	}

	assert_int_equal(rc, 0);
	assert_int_equal(hid_on, 1);
	assert_int_equal(failed, 0);
	assert_int_equal(phase, 9);
	assert_int_equal(R.opens, 3);
	assert_int_equal(R.gones, 3); /* dropped, unplugged, shut down */
	assert_int_equal(R.frames, 55);
	assert_int_equal(ctr.connects, 3);
	assert_int_equal(ctr.banned, 1);
	assert_int_equal(ctr.bad[-RT_HID_BAD_COUNT], 8);
	assert_int_equal(ctr.bad[-RT_HID_OVERSIZED], 1);
	assert_int_equal(ctr.identified, 3);
	assert_int_equal(ctr.ring_full, 0);
	assert_int_equal(F.opens, 3);
	assert_int_equal(F.closes, 3); /* every reader joined, every handle closed */
	assert_true(R.session[0] != R.session[1] && R.session[1] != R.session[2]);
	assert_non_null(strstr(logbuf, "device suit1 (1209:7650, serial FAKE-1, " FAKE_PATH
	                               "): connected through hidraw: stream suit1"));
	assert_non_null(strstr(logbuf, "device suit1: model \"emulated suit\", protocol 1"));
	assert_non_null(strstr(logbuf, "warning: device suit1 (1209:7650, serial FAKE-1, " FAKE_PATH
	                               "): dropped: 8 malformed reports in a row (the last: report "
	                               "0x01: count 12 > 11 slots); ignored until it is unplugged "
	                               "and plugged in again"));
	assert_non_null(strstr(logbuf, "device at " FAKE_PATH " unplugged: it was dropped"));
	assert_non_null(strstr(logbuf, "): disconnected (unplugged); stream suit1 keeps its "
	                               "subscribers"));
}

int main(void)
{
	rd_log_init(RD_LOG_INFO);
	const struct CMUnitTest tests[] = {
	    cmocka_unit_test(test_hidraw_backend),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
