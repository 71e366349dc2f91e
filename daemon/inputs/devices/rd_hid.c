/* retargetd: the hidraw backend — HID devices through hidapi's hidraw
 * backend, one reader thread each; hot-plug by a udev monitor.
 *
 * Why a thread: hidapi gives no descriptor to put in the event loop, and a
 * read, or the identification feature report (an ioctl the kernel may hold
 * for its 5 s timeout when the device does not answer), must never block
 * the loop. The reader only does I/O on its own device — identify, then
 * hid_read_timeout in a loop — and pushes what it read, with the time it
 * read it, into its device's ring (rd_ring.h: lock-free, one producer, one
 * consumer, slots allocated at open), then writes the eventfd all readers
 * share. The loop drains the rings and does everything else: parsing, the
 * garbage rule, streams. Enumeration and open (hid_enumerate,
 * hid_open_path: sysfs and an open(2), quick) and close run in the loop,
 * so hidapi's process-wide error string is only touched by one thread.
 *
 * Reads use a 4 KiB buffer so a report longer than 64 bytes is seen at its
 * real length (hidraw hands over whatever the device sent, up to the
 * buffer). The reader wakes every HID_POLL_MS to see whether it was asked
 * to stop: closing a device costs at most that, off the loop.
 */
#include <errno.h>
#include <limits.h>
#include <pthread.h>
#include <signal.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <sys/eventfd.h>
#include <time.h>
#include <unistd.h>
#include <wchar.h>

#include <hidapi.h>
#include <libudev.h>

#include "rd_device.h"
#include "rd_loop.h"
#include "rd_ring.h"
#include "rt_solver.h" /* rt_now_ns */

#define HID_RING         512  /* reports a reader may be ahead of the loop */
#define HID_POLL_MS      50   /* a reader checks its stop flag this often */
#define HID_READ_MAX     4096 /* read buffer: longer reports are seen as such */
#define HID_FEATURE_MAX  256  /* feature report buffer */
#define HID_STACK        (256 * 1024)
#define HID_STOP_WAIT_NS (7LL * 1000000000) /* shutdown: > the kernel's 5 s */

enum { MSG_REPORT, MSG_IDENT, MSG_CONFIG, MSG_LOST, MSG_EXIT };

/* One ring slot. For MSG_IDENT with len >= 0, data is the report; for
 * MSG_IDENT with len < 0, MSG_CONFIG with len < 0 and MSG_LOST, data is
 * a NUL-terminated message. */
typedef struct hid_msg {
	int32_t kind;
	int32_t len;
	int64_t rx_ns;
	uint8_t data[RT_HID_REPORT_LEN];
} hid_msg;

typedef struct hid_dev {
	hid_device *h;
	pthread_t th;
	int th_live;
	_Atomic int stop;
	int evfd;
	int rate_hz;
	rd_ring ring;
	uint64_t full_seen;
	rd_dev *dev;
} hid_dev;

typedef struct hid_state {
	int evfd;
	struct udev *udev;
	struct udev_monitor *mon;
	int mon_fd;
} hid_state;

/* hidapi's wide strings, as ASCII (serial numbers are). */
static void narrow(const wchar_t *w, char *out, size_t cap)
{
	size_t i = 0;
	for (; w && w[i] && i + 1 < cap; i++)
		out[i] = w[i] >= 0x20 && w[i] < 0x7f ? (char)w[i] : '?';
	out[i] = 0;
}

/* ------------------------------------------------------------- reader */

static void wake(hid_dev *h)
{
	uint64_t one = 1;
	if (write(h->evfd, &one, sizeof one) < 0) {
		/* EAGAIN: the counter is already non-zero, the loop will look */
	}
}

/* Control messages must arrive: wait for room (the loop always drains). */
static void push_reliable(hid_dev *h, const hid_msg *m)
{
	while (rd_ring_push(&h->ring, m)) {
		wake(h);
		struct timespec ts = {0, 1000000};
		nanosleep(&ts, NULL);
	}
	wake(h);
}

static void text_msg(hid_msg *m, int kind, const char *s)
{
	memset(m, 0, sizeof *m);
	m->kind = kind;
	m->len = -1;
	m->rx_ns = rt_now_ns();
	snprintf((char *)m->data, sizeof m->data, "%s", s);
}

static void *reader(void *arg)
{
	hid_dev *h = arg;
	sigset_t all;
	sigfillset(&all);
	pthread_sigmask(SIG_BLOCK, &all, NULL);
	uint8_t buf[HID_READ_MAX];
	char text[RT_HID_REPORT_LEN];
	hid_msg m;

	/* identification: feature report 0x03 */
	memset(buf, 0, HID_FEATURE_MAX);
	buf[0] = RT_HID_ID_IDENT;
	int n = hid_get_feature_report(h->h, buf, HID_FEATURE_MAX);
	if (n < 0) {
		narrow(hid_error(h->h), text, sizeof text);
		text_msg(&m, MSG_IDENT, text);
	} else {
		memset(&m, 0, sizeof m);
		m.kind = MSG_IDENT;
		m.len = n;
		memcpy(m.data, buf, (size_t)(n < RT_HID_REPORT_LEN ? n : RT_HID_REPORT_LEN));
	}
	push_reliable(h, &m);

	if (h->rate_hz > 0 && !atomic_load(&h->stop)) {
		rt_hid_config c = {.rate_hz = (uint16_t)h->rate_hz, .streaming = 1};
		rt_hid_pack_config(&c, buf, NULL, 0);
		n = hid_send_feature_report(h->h, buf, RT_HID_REPORT_LEN);
		if (n < 0) {
			narrow(hid_error(h->h), text, sizeof text);
			text_msg(&m, MSG_CONFIG, text);
		} else {
			memset(&m, 0, sizeof m);
			m.kind = MSG_CONFIG;
			m.len = n;
		}
		push_reliable(h, &m);
	}

	while (!atomic_load_explicit(&h->stop, memory_order_relaxed)) {
		n = hid_read_timeout(h->h, buf, sizeof buf, HID_POLL_MS);
		if (n == 0)
			continue;
		int64_t rx = rt_now_ns();
		if (n < 0) {
			/* poll()'s POLLHUP/POLLERR (unplugged) leaves hidapi's
			 * error at "Success" */
			narrow(hid_error(h->h), text, sizeof text);
			text_msg(&m, MSG_LOST, strcmp(text, "Success") ? text : "unplugged");
			push_reliable(h, &m);
			break;
		}
		m.kind = MSG_REPORT;
		m.len = n;
		m.rx_ns = rx;
		memcpy(m.data, buf, (size_t)(n < RT_HID_REPORT_LEN ? n : RT_HID_REPORT_LEN));
		if (rd_ring_push(&h->ring, &m) == 0)
			wake(h);
		/* full: counted by the ring; the loop is behind, the report lost */
	}
	memset(&m, 0, sizeof m);
	m.kind = MSG_EXIT;
	push_reliable(h, &m);
	return NULL;
}

/* ------------------------------------------------------------ the loop */

static void release(rd_devices *m, rd_dev *dev, hid_dev *h)
{
	if (h->th_live)
		pthread_join(h->th, NULL);
	hid_close(h->h);
	rd_ring_free(&h->ring);
	free(h);
	rd_dev_closed(m, dev);
}

/* Handle what dev's reader sent; 1 if more is waiting. */
static int drain(rd_devices *m, rd_dev *dev, hid_dev *h)
{
	hid_msg msg;
	int budget = HID_RING;
	while (budget-- > 0 && rd_ring_pop(&h->ring, &msg)) {
		switch (msg.kind) {
		case MSG_REPORT: rd_dev_input(m, dev, msg.data, (size_t)msg.len, msg.rx_ns); break;
		case MSG_IDENT:
			rd_dev_identified(m, dev, msg.data, msg.len,
			                  msg.len < 0 ? (const char *)msg.data : NULL);
			break;
		case MSG_CONFIG:
			if (dev->state != RD_DEV_OPEN)
				break;
			if (msg.len < 0)
				rd_log(
				    RD_LOG_NOTICE,
				    "device %s: could not set its frame rate (feature report 0x04: "
				    "%s)",
				    dev->spec->def.name, (const char *)msg.data);
			else
				rd_log(RD_LOG_INFO, "device %s: frame rate set to %d Hz",
				       dev->spec->def.name, dev->spec->def.rate_hz);
			break;
		case MSG_LOST: rd_dev_lost(m, dev, (const char *)msg.data); break;
		case MSG_EXIT:
			if (dev->state == RD_DEV_OPEN)
				rd_dev_lost(m, dev, "reader stopped");
			release(m, dev, h);
			return 0;
		}
	}
	uint64_t full = atomic_load_explicit(&h->ring.full, memory_order_relaxed);
	dev->c.ring_full += full - h->full_seen;
	h->full_seen = full;
	return rd_ring_count(&h->ring) > 0;
}

static void on_event(void *ctx, int fd, uint32_t events)
{
	rd_devices *m = ctx;
	(void)events;
	uint64_t n;
	if (read(fd, &n, sizeof n) < 0) {
		/* EAGAIN: a wakeup already consumed */
	}
	/* a snapshot: draining one device can free only that device */
	rd_dev *devs[2 * RD_MAX_DEVICES];
	hid_dev *hs[2 * RD_MAX_DEVICES];
	int nd = 0;
	rd_dev *d;
	for (int i = 0; (d = rd_devices_each(m, &i)) && nd < 2 * RD_MAX_DEVICES;)
		if (d->be == &rd_backend_hidraw && d->bdata) {
			devs[nd] = d;
			hs[nd++] = d->bdata;
		}
	int more = 0;
	for (int i = 0; i < nd; i++)
		more |= drain(m, devs[i], hs[i]);
	if (more) {
		/* come back after this wakeup's solves */
		hid_state *st = m->hid;
		uint64_t one = 1;
		if (write(st->evfd, &one, sizeof one) < 0) {
			/* EAGAIN: already signalled */
		}
	}
	rd_devices_run_pending(m);
}

static void on_udev(void *ctx, int fd, uint32_t events)
{
	rd_devices *m = ctx;
	hid_state *st = m->hid;
	(void)fd;
	(void)events;
	struct udev_device *ud;
	while ((ud = udev_monitor_receive_device(st->mon))) {
		const char *action = udev_device_get_action(ud);
		rd_log(RD_LOG_DEBUG, "udev: %s %s", action ? action : "?",
		       udev_device_get_devnode(ud) ? udev_device_get_devnode(ud) : "");
		m->hotplug_events++;
		m->scan_pending = 1;
		udev_device_unref(ud);
	}
	rd_devices_run_pending(m);
}

/* ------------------------------------------------------------ backend */

static int hid_start(rd_devices *m, rt_err *err)
{
	if (hid_init())
		return rt_err_set(err, RT_ERR_IO, "hid_init failed");
	hid_state *st = calloc(1, sizeof *st);
	if (!st)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	st->mon_fd = -1;
	st->evfd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
	if (st->evfd < 0) {
		int e = errno;
		free(st);
		return rt_err_set(err, RT_ERR_IO, "eventfd: %s", strerror(e));
	}
	if (rd_loop_add(m->loop, st->evfd, EPOLLIN, on_event, m, err)) {
		close(st->evfd);
		free(st);
		return RT_ERR_IO;
	}
	m->hid = st;
	/* hot-plug: udev's events (after its rules ran: the node has its
	 * group and mode by then) */
	st->udev = udev_new();
	if (st->udev)
		st->mon = udev_monitor_new_from_netlink(st->udev, "udev");
	rt_err e;
	if (st->mon && !udev_monitor_filter_add_match_subsystem_devtype(st->mon, "hidraw", NULL) &&
	    !udev_monitor_enable_receiving(st->mon) &&
	    (st->mon_fd = udev_monitor_get_fd(st->mon)) >= 0 &&
	    !rd_loop_add(m->loop, st->mon_fd, EPOLLIN, on_udev, m, &e)) {
		m->hotplug = access("/run/udev/control", F_OK) == 0;
		if (!m->hotplug)
			rd_log(RD_LOG_INFO, "devices: udevd is not running: rescanning every %d ms",
			       m->rescan_ms);
	} else {
		if (st->mon)
			udev_monitor_unref(st->mon);
		st->mon = NULL;
		st->mon_fd = -1;
		rd_log(RD_LOG_INFO, "devices: no udev monitor: rescanning every %d ms",
		       m->rescan_ms);
	}
	return 0;
}

static void hid_stop(rd_devices *m)
{
	hid_state *st = m->hid;
	if (!st)
		return;
	rd_dev *d;
	for (int i = 0; (d = rd_devices_each(m, &i));)
		if (d->be == &rd_backend_hidraw && d->bdata)
			atomic_store(&((hid_dev *)d->bdata)->stop, 1);
	/* wait for every reader's EXIT, throwing its reports away */
	int64_t until = rt_now_ns() + HID_STOP_WAIT_NS;
	for (;;) {
		int left = 0;
		for (int i = 0; (d = rd_devices_each(m, &i));) {
			if (d->be != &rd_backend_hidraw || !d->bdata)
				continue;
			hid_dev *h = d->bdata;
			hid_msg msg;
			int exited = 0;
			while (!exited && rd_ring_pop(&h->ring, &msg))
				exited = msg.kind == MSG_EXIT;
			if (exited) {
				d->state = RD_DEV_CLOSING;
				release(m, d, h);
				i = left = 0; /* the list may have changed */
			} else {
				left++;
			}
		}
		if (!left)
			break;
		if (rt_now_ns() > until) {
			rd_log(RD_LOG_ERR, "devices: %d hidraw readers did not stop; leaving them",
			       left);
			break;
		}
		struct timespec ts = {0, 2000000};
		nanosleep(&ts, NULL);
	}
	if (st->mon) {
		rd_loop_del(m->loop, st->mon_fd);
		udev_monitor_unref(st->mon);
	}
	if (st->udev)
		udev_unref(st->udev);
	rd_loop_del(m->loop, st->evfd);
	close(st->evfd);
	free(st);
	m->hid = NULL;
	hid_exit();
}

/* A hidraw node's identity: its HID device (…/0003:1209:7650.0004), whose
 * instance number is new each time the device is plugged in, even when the
 * node's name (hidraw0) comes back. */
static void identity(const char *path, char *out, size_t cap)
{
	const char *base = strrchr(path, '/');
	base = base ? base + 1 : path;
	char link[300], real[PATH_MAX];
	snprintf(link, sizeof link, "/sys/class/hidraw/%s/device", base);
	if (realpath(link, real))
		snprintf(out, cap, "hid:%.240s", real);
	else
		snprintf(out, cap, "hid:%.240s", path);
}

static void hid_scan(rd_devices *m)
{
	for (int i = 0; i < m->ndev; i++) {
		uint16_t vid = m->dev[i]->spec->def.vid, pid = m->dev[i]->spec->def.pid;
		int dup = 0;
		for (int k = 0; k < i && !dup; k++)
			dup = m->dev[k]->spec->def.vid == vid && m->dev[k]->spec->def.pid == pid;
		if (dup)
			continue;
		struct hid_device_info *list = hid_enumerate(vid, pid);
		for (struct hid_device_info *p = list; p; p = p->next) {
			if (p->vendor_id != vid || p->product_id != pid || !p->path)
				continue;
			rd_found f;
			memset(&f, 0, sizeof f);
			f.be = &rd_backend_hidraw;
			f.vid = vid;
			f.pid = pid;
			narrow(p->serial_number, f.serial, sizeof f.serial);
			snprintf(f.path, sizeof f.path, "%s", p->path);
			identity(p->path, f.id, sizeof f.id);
			rd_devices_found(m, &f);
		}
		hid_free_enumeration(list);
	}
}

static int hid_open_dev(rd_devices *m, rd_dev *dev, const rd_found *f, rt_err *err)
{
	hid_state *st = m->hid;
	hid_dev *h = calloc(1, sizeof *h);
	if (!h)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	int rc = rd_ring_init(&h->ring, HID_RING, sizeof(hid_msg), err);
	if (rc) {
		free(h);
		return rc;
	}
	h->h = hid_open_path(f->path);
	if (!h->h) {
		char e[200];
		narrow(hid_error(NULL), e, sizeof e);
		rd_ring_free(&h->ring);
		free(h);
		return rt_err_set(
		    err, RT_ERR_IO, "%s: %s%s", f->path, e,
		    strstr(e, "ermission")
		        ? " (the udev rule 70-retargetd.rules gives it to group "
		          "retargetd: is the rule installed for this VID:PID, and the "
		          "daemon in the group?)"
		        : "");
	}
	h->evfd = st->evfd;
	h->rate_hz = dev->spec->def.rate_hz;
	h->dev = dev;
	atomic_init(&h->stop, 0);
	pthread_attr_t attr;
	pthread_attr_init(&attr);
	pthread_attr_setstacksize(&attr, HID_STACK);
	rc = pthread_create(&h->th, &attr, reader, h);
	pthread_attr_destroy(&attr);
	if (rc) {
		hid_close(h->h);
		rd_ring_free(&h->ring);
		free(h);
		return rt_err_set(err, RT_ERR_IO, "%s: reader thread: %s", f->path, strerror(rc));
	}
	h->th_live = 1;
	dev->bdata = h;
	return 0;
}

static void hid_close_dev(rd_devices *m, rd_dev *dev)
{
	(void)m;
	hid_dev *h = dev->bdata;
	if (h)
		atomic_store(&h->stop, 1); /* its EXIT comes through the ring */
}

const rd_dev_backend rd_backend_hidraw = {
    .name = "hidraw",
    .start = hid_start,
    .stop = hid_stop,
    .scan = hid_scan,
    .open = hid_open_dev,
    .close = hid_close_dev,
    .tick = NULL,
};
