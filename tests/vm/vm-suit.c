/* vm-suit: a distance-sensor suit, emulated against the real kernel in the
 * vm_devices guest. It plays a recording of 64-byte reports (suit-record) at
 * a steady frame rate through one of three device paths:
 *
 *   --uhid        /dev/uhid: a HID device (hid-generic -> hidraw) with the
 *                 report descriptor of proto/HID.md; answers GET_REPORT for
 *                 the identification (0x03) and configuration (0x04) feature
 *                 reports and SET_REPORT for 0x04; SIGUSR1 destroys it
 *                 (unplug), SIGUSR2 creates it again (replug).
 *   --hidg DEV    the device side of a configfs f_hid gadget (/dev/hidg0):
 *                 the same reports over USB (usbhid -> hidraw). Writes are
 *                 non-blocking: they only complete while the host polls
 *                 (someone has the hidraw node open), so a frame that cannot
 *                 start is dropped, as a device with a full FIFO would.
 *   --ffs DIR     a FunctionFS (usb_f_fs) vendor-class interface mounted at
 *                 DIR: class 0xFF, one 64-byte interrupt IN endpoint carrying
 *                 the same reports, vendor control requests 0x03 (IN:
 *                 identification) and 0x04 (IN/OUT: configuration). Writes
 *                 the descriptors, then waits for the host.
 *
 * Options: --rec FILE, --rate HZ (frames a second, 30), --serial S (the
 * uhid device's uniq; gadgets get theirs from configfs), --vid/--pid (uhid),
 * --frames N (stop after N), --bad garbage|oversized|short and --bad-after N
 * (after N good frames every report is bad: "garbage" keeps report id 1 and
 * the frame layout but has a count over 11 and random slots; "oversized" is
 * a valid report followed by 136 more bytes (uhid only: f_hid truncates to
 * the report length); "short" is the first 20 bytes; "badid" has report id
 * 0x55; "mixed" is short and badid in turn. The kernel drops short reports
 * and undeclared report ids before hidraw: those are for --ffs, where
 * libusb passes every byte). --descriptor writes
 * the report descriptor to stdout and exits.
 *
 * --pause-file F: while F exists no frame is sent (the device stays plugged
 * in and answers its requests: a suit that stopped measuring).
 *
 * SIGTERM/SIGINT stop it; it prints what it did on stderr, one line per
 * event, "vm-suit SERIAL: ...", and a summary at exit.
 */
#include <endian.h>
#include <errno.h>
#include <fcntl.h>
#include <linux/uhid.h>
#include <linux/usb/ch9.h>
#include <linux/usb/functionfs.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "rt_hid.h"

enum { T_UHID, T_HIDG, T_FFS };
enum { BAD_NONE, BAD_GARBAGE, BAD_OVERSIZED, BAD_SHORT, BAD_ID, BAD_MIXED };

static struct {
	int transport;
	const char *dev; /* hidg node or ffs mount */
	const char *serial;
	const char *pause_file;
	unsigned vid, pid;
	double rate;
	long max_frames;
	int bad;
	long bad_after;
	/* recording */
	uint8_t *rec;
	long nrep;
	long *frame_start; /* first report of each frame */
	int *frame_len;
	long nframes;
	int nodes, anchors;
	/* state */
	int fd;		/* uhid fd, hidg fd, ffs ep1 */
	int ep0;	/* ffs */
	int created;	/* uhid device exists */
	int streaming;	/* configuration: streaming on */
	int cfg_rate;	/* configuration: requested frame rate (0 default) */
	volatile int enabled; /* ffs: the host configured the interface */
	uint64_t rng;
	unsigned mixed_turn;
	/* counters */
	long frames_sent, frames_dropped, reports_sent, bad_sent, opens, closes,
		get_reports, set_reports, outputs, write_errors;
	pthread_mutex_t lock;
} S = {
	.vid = RT_HID_DEFAULT_VID,
	.pid = RT_HID_DEFAULT_PID,
	.rate = 30,
	.serial = "vm-suit",
	.streaming = 1,
	.fd = -1,
	.ep0 = -1,
	.rng = 0x9E3779B97F4A7C15ull,
	.lock = PTHREAD_MUTEX_INITIALIZER,
};

static volatile sig_atomic_t g_stop, g_unplug, g_replug;

static double now_s(void)
{
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	return (double)t.tv_sec + t.tv_nsec * 1e-9;
}

static void say(const char *fmt, ...)
{
	char buf[512];
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(buf, sizeof buf, fmt, ap);
	va_end(ap);
	fprintf(stderr, "vm-suit %s: %s\n", S.serial, buf);
}

static void die(const char *fmt, ...)
{
	char buf[512];
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(buf, sizeof buf, fmt, ap);
	va_end(ap);
	fprintf(stderr, "vm-suit %s: error: %s\n", S.serial, buf);
	exit(1);
}

static uint8_t rnd8(void)
{
	S.rng ^= S.rng << 13;
	S.rng ^= S.rng >> 7;
	S.rng ^= S.rng << 17;
	return (uint8_t)(S.rng >> 24);
}

static void on_signal(int sig)
{
	if (sig == SIGUSR1)
		g_unplug = 1;
	else if (sig == SIGUSR2)
		g_replug = 1;
	else
		g_stop = 1;
}

static void load_recording(const char *path)
{
	FILE *f = fopen(path, "rb");
	if (!f)
		die("%s: %s", path, strerror(errno));
	fseek(f, 0, SEEK_END);
	long size = ftell(f);
	rewind(f);
	if (size <= 0 || size % RT_HID_REPORT_LEN)
		die("%s: not a recording of %d-byte reports", path, RT_HID_REPORT_LEN);
	S.nrep = size / RT_HID_REPORT_LEN;
	S.rec = malloc((size_t)size);
	S.frame_start = malloc(sizeof(long) * (size_t)S.nrep);
	S.frame_len = malloc(sizeof(int) * (size_t)S.nrep);
	if (!S.rec || !S.frame_start || !S.frame_len ||
	    fread(S.rec, 1, (size_t)size, f) != (size_t)size)
		die("%s: cannot read", path);
	fclose(f);
	long start = 0;
	for (long r = 0; r < S.nrep; r++) {
		const uint8_t *p = S.rec + r * RT_HID_REPORT_LEN;
		char why[200];
		rt_hid_input in;
		if (rt_hid_parse_input(p, RT_HID_REPORT_LEN, &in, why, sizeof why) < 0)
			die("%s: report %ld: %s", path, r, why);
		for (int i = 0; i < in.n && in.id == RT_HID_ID_DIST; i++) {
			int a = in.dist[i].a, b = in.dist[i].b;
			if (a + 1 > S.nodes)
				S.nodes = a + 1;
			if (b < RT_HID_ANCHOR_BASE && b + 1 > S.nodes)
				S.nodes = b + 1;
			if (b >= RT_HID_ANCHOR_BASE && b - RT_HID_ANCHOR_BASE + 1 > S.anchors)
				S.anchors = b - RT_HID_ANCHOR_BASE + 1;
		}
		if (in.flags & RT_HID_FLAG_LAST) {
			S.frame_start[S.nframes] = start;
			S.frame_len[S.nframes] = (int)(r + 1 - start);
			S.nframes++;
			start = r + 1;
		}
	}
	if (!S.nframes)
		die("%s: no complete frame", path);
}

static void ident(uint8_t *rep)
{
	char model[32];
	snprintf(model, sizeof model, "vm-suit %s",
		 S.transport == T_UHID ? "uhid" : S.transport == T_HIDG ? "usb-hid" : "usb-vendor");
	rt_hid_ident id = {.version = RT_HID_PROTOCOL_VERSION,
			   .kind = RT_HID_KIND_SUIT,
			   .nodes = (uint8_t)S.nodes,
			   .anchors = (uint8_t)S.anchors,
			   .max_rate_hz = 240};
	snprintf(id.model, sizeof id.model, "%s", model);
	char why[200];
	if (rt_hid_pack_ident(&id, rep, why, sizeof why) < 0)
		die("identification: %s", why);
}

static void config(uint8_t *rep)
{
	rt_hid_config c = {.rate_hz = (uint16_t)S.cfg_rate, .streaming = S.streaming};
	char why[200];
	if (rt_hid_pack_config(&c, rep, why, sizeof why) < 0)
		die("configuration: %s", why);
}

static void apply_config(const uint8_t *rep, size_t len)
{
	rt_hid_config c;
	char why[200];
	if (rt_hid_parse_config(rep, len, &c, why, sizeof why) < 0) {
		say("configuration refused: %s", why);
		return;
	}
	pthread_mutex_lock(&S.lock);
	S.cfg_rate = c.rate_hz;
	S.streaming = c.streaming;
	pthread_mutex_unlock(&S.lock);
	say("configuration set: rate %d Hz, streaming %s", c.rate_hz, c.streaming ? "on" : "off");
}

/* ------------------------------------------------------------------ uhid */

static void uhid_write(const struct uhid_event *ev, size_t len)
{
	ssize_t n = write(S.fd, ev, len);
	if (n < 0 && errno != EINVAL) /* EINVAL: input before the device started */
		die("/dev/uhid: write: %s", strerror(errno));
	if (n < 0)
		S.write_errors++;
}

static void uhid_create(void)
{
	static struct uhid_event ev;
	size_t dlen = sizeof rt_hid_descriptor_suit;
	const uint8_t *d = rt_hid_descriptor_suit;
	memset(&ev, 0, sizeof ev);
	ev.type = UHID_CREATE2;
	snprintf((char *)ev.u.create2.name, sizeof ev.u.create2.name, "retargetd vm-suit %s", S.serial);
	snprintf((char *)ev.u.create2.phys, sizeof ev.u.create2.phys, "vm-suit/%s", S.serial);
	snprintf((char *)ev.u.create2.uniq, sizeof ev.u.create2.uniq, "%s", S.serial);
	ev.u.create2.rd_size = (uint16_t)dlen;
	ev.u.create2.bus = 0x03; /* BUS_USB */
	ev.u.create2.vendor = S.vid;
	ev.u.create2.product = S.pid;
	ev.u.create2.version = 0x0100;
	memcpy(ev.u.create2.rd_data, d, dlen);
	uhid_write(&ev, sizeof ev);
	S.created = 1;
	say("uhid device created (%04x:%04x)", S.vid, S.pid);
}

static void uhid_destroy(void)
{
	struct uhid_event ev = {.type = UHID_DESTROY};
	uhid_write(&ev, offsetof(struct uhid_event, u));
	S.created = 0;
}

static void uhid_event(void)
{
	static struct uhid_event ev, re;
	ssize_t n = read(S.fd, &ev, sizeof ev);
	if (n < 0) {
		if (errno == EINTR || errno == EAGAIN)
			return;
		die("/dev/uhid: read: %s", strerror(errno));
	}
	memset(&re, 0, sizeof re);
	switch (ev.type) {
	case UHID_START:
		say("uhid start");
		break;
	case UHID_STOP:
		say("uhid stop");
		break;
	case UHID_OPEN:
		S.opens++;
		say("opened by the host (%ld)", S.opens);
		break;
	case UHID_CLOSE:
		S.closes++;
		say("closed by the host (%ld)", S.closes);
		break;
	case UHID_OUTPUT:
		S.outputs++;
		break;
	case UHID_GET_REPORT:
		S.get_reports++;
		re.type = UHID_GET_REPORT_REPLY;
		re.u.get_report_reply.id = ev.u.get_report.id;
		if (ev.u.get_report.rnum == RT_HID_ID_IDENT) {
			ident(re.u.get_report_reply.data);
		} else if (ev.u.get_report.rnum == RT_HID_ID_CONFIG) {
			config(re.u.get_report_reply.data);
		} else {
			re.u.get_report_reply.err = EIO;
			uhid_write(&re, sizeof re);
			break;
		}
		re.u.get_report_reply.size = RT_HID_REPORT_LEN;
		uhid_write(&re, sizeof re);
		break;
	case UHID_SET_REPORT:
		S.set_reports++;
		re.type = UHID_SET_REPORT_REPLY;
		re.u.set_report_reply.id = ev.u.set_report.id;
		if (ev.u.set_report.rnum == RT_HID_ID_CONFIG)
			apply_config(ev.u.set_report.data, ev.u.set_report.size);
		else
			re.u.set_report_reply.err = EIO;
		uhid_write(&re, sizeof re);
		break;
	default:
		break;
	}
}

/* ------------------------------------------------------------------ ffs */

static void ffs_setup(const struct usb_ctrlrequest *c)
{
	uint8_t rep[RT_HID_REPORT_LEN];
	unsigned len = le16toh(c->wLength);
	int in = c->bRequestType & USB_DIR_IN;
	int vendor = (c->bRequestType & USB_TYPE_MASK) == USB_TYPE_VENDOR;
	if (vendor && in && (c->bRequest == RT_HID_ID_IDENT || c->bRequest == RT_HID_ID_CONFIG)) {
		if (c->bRequest == RT_HID_ID_IDENT)
			ident(rep);
		else
			config(rep);
		S.get_reports++;
		if (write(S.ep0, rep, len < sizeof rep ? len : sizeof rep) < 0)
			say("ep0: reply: %s", strerror(errno));
		return;
	}
	if (vendor && !in && c->bRequest == RT_HID_ID_CONFIG) {
		ssize_t n = read(S.ep0, rep, len < sizeof rep ? len : sizeof rep);
		S.set_reports++;
		if (n > 0)
			apply_config(rep, (size_t)n);
		return;
	}
	say("ep0: stalling request type 0x%02x request 0x%02x", c->bRequestType, c->bRequest);
	if (in)
		(void)!read(S.ep0, rep, 0);
	else
		(void)!write(S.ep0, rep, 0);
}

static void *ffs_ep0_thread(void *arg)
{
	(void)arg;
	sigset_t all;
	sigfillset(&all);
	pthread_sigmask(SIG_BLOCK, &all, NULL); /* signals go to the player */
	static const char *names[] = {"bind", "unbind", "enable", "disable", "setup", "suspend", "resume"};
	for (;;) {
		struct usb_functionfs_event ev[4];
		ssize_t n = read(S.ep0, ev, sizeof ev);
		if (n < 0) {
			if (errno == EINTR || errno == EAGAIN)
				continue;
			say("ep0: read: %s", strerror(errno));
			return NULL;
		}
		for (size_t i = 0; i < (size_t)n / sizeof ev[0]; i++) {
			if (ev[i].type != FUNCTIONFS_SETUP && ev[i].type < 7)
				say("ffs %s", names[ev[i].type]);
			switch (ev[i].type) {
			case FUNCTIONFS_ENABLE:
				S.enabled = 1;
				S.opens++;
				break;
			case FUNCTIONFS_DISABLE:
			case FUNCTIONFS_UNBIND:
				S.enabled = 0;
				break;
			case FUNCTIONFS_SETUP:
				ffs_setup(&ev[i].u.setup);
				break;
			default:
				break;
			}
		}
	}
}

static void ffs_start(void)
{
	char path[512];
	snprintf(path, sizeof path, "%s/ep0", S.dev);
	S.ep0 = open(path, O_RDWR);
	if (S.ep0 < 0)
		die("%s: %s", path, strerror(errno));
	struct ep_pair {
		struct usb_interface_descriptor intf;
		struct usb_endpoint_descriptor_no_audio ep;
	} __attribute__((packed));
	struct {
		struct usb_functionfs_descs_head_v2 h;
		__le32 fs_count, hs_count;
		struct ep_pair fs, hs;
	} __attribute__((packed)) d;
	memset(&d, 0, sizeof d);
	d.h.magic = htole32(FUNCTIONFS_DESCRIPTORS_MAGIC_V2);
	d.h.length = htole32(sizeof d);
	/* no FUNCTIONFS_ALL_CTRL_RECIP: HID.md's requests go to the interface */
	d.h.flags = htole32(FUNCTIONFS_HAS_FS_DESC | FUNCTIONFS_HAS_HS_DESC);
	d.fs_count = d.hs_count = htole32(2);
	struct ep_pair *pairs[2] = {&d.fs, &d.hs};
	for (int i = 0; i < 2; i++) {
		struct ep_pair *e = pairs[i];
		e->intf.bLength = sizeof e->intf;
		e->intf.bDescriptorType = USB_DT_INTERFACE;
		e->intf.bNumEndpoints = 1;
		e->intf.bInterfaceClass = USB_CLASS_VENDOR_SPEC;
		e->intf.iInterface = 1;
		e->ep.bLength = sizeof e->ep;
		e->ep.bDescriptorType = USB_DT_ENDPOINT;
		e->ep.bEndpointAddress = 1 | USB_DIR_IN;
		e->ep.bmAttributes = USB_ENDPOINT_XFER_INT;
		e->ep.wMaxPacketSize = htole16(RT_HID_REPORT_LEN);
		e->ep.bInterval = i == 0 ? 1 : 4; /* 1 ms at full and high speed */
	}
	static const char str[] = "retargetd suit (vendor class)";
	struct {
		struct usb_functionfs_strings_head h;
		__le16 lang;
		char s[sizeof str];
	} __attribute__((packed)) s;
	s.h.magic = htole32(FUNCTIONFS_STRINGS_MAGIC);
	s.h.length = htole32(sizeof s);
	s.h.str_count = htole32(1);
	s.h.lang_count = htole32(1);
	s.lang = htole16(0x0409);
	memcpy(s.s, str, sizeof str);
	if (write(S.ep0, &d, sizeof d) != (ssize_t)sizeof d)
		die("%s: writing the descriptors: %s", path, strerror(errno));
	if (write(S.ep0, &s, sizeof s) != (ssize_t)sizeof s)
		die("%s: writing the strings: %s", path, strerror(errno));
	snprintf(path, sizeof path, "%s/ep1", S.dev);
	S.fd = open(path, O_RDWR);
	if (S.fd < 0)
		die("%s: %s", path, strerror(errno));
	pthread_t t;
	if (pthread_create(&t, NULL, ffs_ep0_thread, NULL))
		die("pthread_create failed");
	pthread_detach(t);
	say("FunctionFS descriptors written: bind the gadget now");
}

/* ------------------------------------------------------------------ hidg */

static int hidg_open(void)
{
	if (S.fd >= 0)
		return 0;
	S.fd = open(S.dev, O_RDWR | O_NONBLOCK | O_CLOEXEC);
	return S.fd < 0 ? -1 : 0;
}

/* f_hid hands the host's SET_REPORT data (and output reports) to read():
 * the configuration feature report is applied */
static ssize_t hidg_read(void)
{
	uint8_t buf[RT_HID_REPORT_LEN];
	ssize_t n = read(S.fd, buf, sizeof buf);
	if (n <= 0)
		return n;
	if (buf[0] == RT_HID_ID_CONFIG) {
		S.set_reports++;
		apply_config(buf, (size_t)n);
	} else {
		S.outputs++;
	}
	return n;
}

/* write one report to f_hid: wait up to timeout_ms for the host to take the
 * previous one. 1 sent, 0 not taken in time, -1 error (reopen later) */
static int hidg_put(const uint8_t *rep, size_t len, int timeout_ms)
{
	for (;;) {
		ssize_t n = write(S.fd, rep, len);
		if (n >= 0)
			return 1;
		if (errno != EAGAIN && errno != EINTR) {
			S.write_errors++;
			say("%s: write: %s (reopening)", S.dev, strerror(errno));
			close(S.fd);
			S.fd = -1;
			return -1;
		}
		if (g_stop)
			return 0;
		struct pollfd p = {.fd = S.fd, .events = POLLOUT};
		int r = poll(&p, 1, timeout_ms);
		if (r == 0)
			return 0;
		if (p.revents & POLLIN)
			hidg_read();
	}
}

/* ------------------------------------------------------------------ play */

static size_t make_report(uint8_t *out, const uint8_t *src, uint16_t seq, uint32_t ts,
			  int is_bad)
{
	memcpy(out, src, RT_HID_REPORT_LEN);
	rt_hid_put16(out + 1, seq); /* HID.md: sequence at 1, timestamp at 3 */
	rt_hid_put32(out + 3, ts);
	if (!is_bad)
		return RT_HID_REPORT_LEN;
	switch (S.bad) {
	case BAD_GARBAGE:
		for (int i = 9; i < RT_HID_REPORT_LEN; i++)
			out[i] = rnd8();
		out[8] = (uint8_t)(200 + rnd8() % 56); /* count > 11 */
		return RT_HID_REPORT_LEN;
	case BAD_OVERSIZED:
		for (int i = RT_HID_REPORT_LEN; i < 200; i++)
			out[i] = rnd8();
		return 200;
	case BAD_SHORT:
		return 20;
	case BAD_ID:
		out[0] = 0x55; /* no such report (hidraw never passes it on) */
		return RT_HID_REPORT_LEN;
	case BAD_MIXED: /* short and bad id in turn */
		if (S.mixed_turn++ & 1)
			return 20;
		out[0] = 0x55;
		return RT_HID_REPORT_LEN;
	default:
		return RT_HID_REPORT_LEN;
	}
}

/* send frame f with sequence seq; returns 1 sent, 0 dropped */
static int send_frame(long f, uint16_t seq, uint32_t ts, double deadline)
{
	static uint8_t rep[512];
	int is_bad = S.bad != BAD_NONE && S.frames_sent >= S.bad_after;
	if (S.transport == T_UHID) {
		static struct uhid_event ev;
		if (!S.created)
			return 0;
		for (int i = 0; i < S.frame_len[f]; i++) {
			size_t n = make_report(ev.u.input2.data, S.rec + (S.frame_start[f] + i) * RT_HID_REPORT_LEN,
					       seq, ts, is_bad);
			ev.type = UHID_INPUT2;
			ev.u.input2.size = (uint16_t)n;
			uhid_write(&ev, offsetof(struct uhid_event, u.input2.data) + n);
			S.reports_sent++;
		}
	} else if (S.transport == T_HIDG) {
		if (hidg_open() < 0)
			return 0;
		for (int i = 0; i < S.frame_len[f]; i++) {
			size_t n = make_report(rep, S.rec + (S.frame_start[f] + i) * RT_HID_REPORT_LEN,
					       seq, ts, is_bad);
			int wait_ms = (int)((deadline - now_s()) * 1000);
			if (i > 0 || wait_ms < 1)
				wait_ms = i > 0 ? 1000 : 1;
			int r = hidg_put(rep, n < RT_HID_REPORT_LEN ? n : RT_HID_REPORT_LEN, wait_ms);
			if (r <= 0) {
				if (i > 0)
					say("frame %u cut after %d reports", seq, i);
				return 0;
			}
			S.reports_sent++;
		}
	} else {
		if (!S.enabled)
			return 0;
		for (int i = 0; i < S.frame_len[f]; i++) {
			size_t n = make_report(rep, S.rec + (S.frame_start[f] + i) * RT_HID_REPORT_LEN,
					       seq, ts, is_bad);
			if (n > RT_HID_REPORT_LEN)
				n = RT_HID_REPORT_LEN;
			ssize_t w = write(S.fd, rep, n);
			if (w < 0) {
				if (errno != EINTR) {
					S.write_errors++;
					if (S.enabled)
						say("ep1: write: %s", strerror(errno));
				}
				return 0;
			}
			S.reports_sent++;
		}
	}
	if (is_bad)
		S.bad_sent++;
	return 1;
}

/* wait until t, serving the device meanwhile */
static void wait_until(double t)
{
	for (;;) {
		double left = t - now_s();
		if (left <= 0 || g_stop || g_unplug || g_replug)
			return;
		int ms = (int)(left * 1000) + 1;
		if (S.transport == T_UHID) {
			struct pollfd p = {.fd = S.fd, .events = POLLIN};
			if (poll(&p, 1, ms) > 0)
				uhid_event();
		} else if (S.transport == T_HIDG && S.fd >= 0) {
			struct pollfd p = {.fd = S.fd, .events = POLLIN};
			if (poll(&p, 1, ms) > 0 && hidg_read() <= 0)
				usleep(1000);
		} else {
			struct timespec ts = {.tv_sec = ms / 1000, .tv_nsec = (ms % 1000) * 1000000L};
			nanosleep(&ts, NULL);
		}
	}
}

static void usage(void)
{
	fprintf(stderr, "usage: vm-suit --uhid|--hidg DEV|--ffs DIR --rec FILE [--rate HZ] [--serial S]\n"
			"               [--vid V] [--pid P] [--frames N] [--bad garbage|oversized|short|badid|mixed]\n"
			"               [--bad-after N] [--pause-file F]\n"
			"       vm-suit --descriptor\n");
	exit(2);
}

int main(int argc, char **argv)
{
	const char *rec = NULL;
	int have_transport = 0;
	setvbuf(stderr, NULL, _IOLBF, 0);
	for (int i = 1; i < argc; i++) {
		const char *a = argv[i];
		if (!strcmp(a, "--descriptor")) {
			size_t n = sizeof rt_hid_descriptor_suit;
			return fwrite(rt_hid_descriptor_suit, 1, n, stdout) == n ? 0 : 1;
		}
		if (!strcmp(a, "--uhid")) {
			S.transport = T_UHID;
			have_transport = 1;
			continue;
		}
		if (i + 1 >= argc)
			usage();
		const char *v = argv[++i];
		if (!strcmp(a, "--hidg")) {
			S.transport = T_HIDG;
			S.dev = v;
			have_transport = 1;
		} else if (!strcmp(a, "--ffs")) {
			S.transport = T_FFS;
			S.dev = v;
			have_transport = 1;
		} else if (!strcmp(a, "--rec"))
			rec = v;
		else if (!strcmp(a, "--rate"))
			S.rate = atof(v);
		else if (!strcmp(a, "--serial"))
			S.serial = v;
		else if (!strcmp(a, "--pause-file"))
			S.pause_file = v;
		else if (!strcmp(a, "--vid"))
			S.vid = (unsigned)strtoul(v, NULL, 16);
		else if (!strcmp(a, "--pid"))
			S.pid = (unsigned)strtoul(v, NULL, 16);
		else if (!strcmp(a, "--frames"))
			S.max_frames = atol(v);
		else if (!strcmp(a, "--bad-after"))
			S.bad_after = atol(v);
		else if (!strcmp(a, "--bad")) {
			S.bad = !strcmp(v, "garbage")	  ? BAD_GARBAGE
				: !strcmp(v, "oversized") ? BAD_OVERSIZED
				: !strcmp(v, "short")	  ? BAD_SHORT
				: !strcmp(v, "badid")	  ? BAD_ID
				: !strcmp(v, "mixed")	  ? BAD_MIXED
							  : -1;
			if (S.bad < 0)
				usage();
		} else
			usage();
	}
	if (!have_transport || !rec || S.rate <= 0)
		usage();
	if (S.bad == BAD_OVERSIZED && S.transport != T_UHID)
		die("--bad oversized needs --uhid (USB transfers stop at the packet size)");
	load_recording(rec);

	struct sigaction sa;
	memset(&sa, 0, sizeof sa);
	sa.sa_handler = on_signal; /* no SA_RESTART: blocking writes return EINTR */
	sigaction(SIGTERM, &sa, NULL);
	sigaction(SIGINT, &sa, NULL);
	sigaction(SIGUSR1, &sa, NULL);
	sigaction(SIGUSR2, &sa, NULL);
	signal(SIGPIPE, SIG_IGN);

	if (S.transport == T_UHID) {
		S.fd = open("/dev/uhid", O_RDWR | O_CLOEXEC);
		if (S.fd < 0)
			die("/dev/uhid: %s", strerror(errno));
		uhid_create();
	} else if (S.transport == T_FFS) {
		ffs_start();
	}
	say("playing %ld frames (%ld reports) in a loop at %.1f Hz%s", S.nframes, S.nrep, S.rate,
	    S.bad ? ", bad reports later" : "");

	double t0 = now_s(), next = t0;
	long f = 0;
	uint16_t seq = 0;
	while (!g_stop) {
		wait_until(next);
		if (g_stop)
			break;
		if (g_unplug) {
			g_unplug = 0;
			if (S.transport == T_UHID && S.created) {
				uhid_destroy();
				say("unplugged (uhid destroyed) after %ld frames", S.frames_sent);
			}
		}
		if (g_replug) {
			g_replug = 0;
			if (S.transport == T_UHID && !S.created) {
				uhid_create();
				say("replugged");
			}
		}
		double period;
		pthread_mutex_lock(&S.lock);
		int streaming = S.streaming;
		period = 1.0 / (S.cfg_rate > 0 ? S.cfg_rate : S.rate);
		pthread_mutex_unlock(&S.lock);
		if (S.pause_file && access(S.pause_file, F_OK) == 0)
			streaming = 0;
		if (now_s() >= next) {
			if (streaming &&
			    send_frame(f, seq, (uint32_t)((next - t0) * 1e6), next + period))
				S.frames_sent++;
			else
				S.frames_dropped++;
			f = (f + 1) % S.nframes;
			seq++;
			next += period;
			/* behind (a blocked write, a slow guest): start again from
			 * now rather than send a burst of frames to catch up */
			if (now_s() - next > 2 * period)
				next = now_s();
			if (S.max_frames && S.frames_sent >= S.max_frames)
				break;
		}
	}
	if (S.transport == T_UHID && S.created)
		uhid_destroy();
	say("stopped: %ld frames sent (%ld bad), %ld not sent, %ld reports, %ld opens, %ld "
	    "closes, %ld get-report, %ld set-report, %ld output, %ld write errors",
	    S.frames_sent, S.bad_sent, S.frames_dropped, S.reports_sent, S.opens, S.closes,
	    S.get_reports, S.set_reports, S.outputs, S.write_errors);
	return 0;
}
