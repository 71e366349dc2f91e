/* vm-probe: what a host program sees of the emulated suits, through the same
 * libraries the daemon uses. Built twice from this file:
 *
 *   vm-hidraw   hidapi's hidraw backend, and a libudev monitor:
 *     read     --vid V --pid P [--serial S] --reports N [--feature]
 *              [--set-config HZ] [--max-gaps G] [--timeout-ms T]
 *     monitor  --subsystem SUB --expect remove,add [--ready FILE] [--timeout-ms T]
 *   vm-libusb   hidapi's libusb backend and libusb itself:
 *     read     (as above, through libusb; also requires the USB strings,
 *              which hidapi converts with iconv)
 *     vendor   --vid V --pid P [--serial S] --reports N: a vendor-class
 *              interface: control request 0x03 (identification), then
 *              interrupt IN transfers
 *     hotplug  --vid V --pid P --expect left,arrived [--ready FILE]
 *
 * "read" and "vendor" check every report as the daemon must (length, report
 * id, count, slots: rt_hid_parse_input) and the frames' sequence numbers: all the
 * reports of a frame share one, the next frame has the next (a reader may
 * start mid-stream: usbhid drops input for ~50 ms after an open). They print
 * one summary line and exit 0 when everything held.
 */
#include <errno.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>
#include <wchar.h>

#include <hidapi/hidapi.h>
#ifdef VM_LIBUSB
#include <libusb-1.0/libusb.h>
#else
#include <libudev.h>
#include <poll.h>
#endif

#include "rt_hid.h"

static struct {
	unsigned vid, pid;
	const char *serial;
	long reports;
	int feature;
	int set_config;
	long max_gaps;
	int timeout_ms;
	const char *expect;
	const char *subsystem;
	const char *ready;
} O = {.vid = RT_HID_DEFAULT_VID, .pid = RT_HID_DEFAULT_PID, .reports = 100, .timeout_ms = 10000};

static const char *prog;

static void fail(const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	fprintf(stdout, "%s: FAIL: ", prog);
	vfprintf(stdout, fmt, ap);
	fputc('\n', stdout);
	va_end(ap);
	fflush(stdout);
	_exit(1); /* not exit: a failure's half-built state is no leak to report */
}

static double now_s(void)
{
	struct timespec t;
	clock_gettime(CLOCK_MONOTONIC, &t);
	return (double)t.tv_sec + t.tv_nsec * 1e-9;
}

static void ready(void)
{
	if (O.ready) {
		FILE *f = fopen(O.ready, "w");
		if (f)
			fclose(f);
	}
}

/* ----------------------------------------------------- the report checker */

typedef struct stream_check {
	long reports, frames, gaps, bad;
	int have_seq, in_frame;
	uint16_t seq, first_seq;
	char why[200];
	double t_first, t_last;
} stream_check;

static void check_report(stream_check *c, const uint8_t *r, size_t n)
{
	rt_hid_input in;
	double t = now_s();
	if (!c->reports)
		c->t_first = t;
	c->t_last = t;
	c->reports++;
	if (rt_hid_parse_input(r, n, &in, c->why, sizeof c->why) < 0 || in.id != RT_HID_ID_DIST) {
		c->bad++;
		return;
	}
	uint16_t s = in.seq;
	if (!c->have_seq) {
		c->have_seq = 1;
		c->first_seq = s;
	} else if (c->in_frame && s != c->seq) {
		c->gaps++; /* the rest of a frame lost */
	} else if (!c->in_frame && s != (uint16_t)(c->seq + 1)) {
		c->gaps++;
	}
	c->seq = s;
	c->in_frame = !(in.flags & RT_HID_FLAG_LAST);
	if (!c->in_frame)
		c->frames++;
}

static int check_done(const stream_check *c, const char *what)
{
	double dt = c->t_last - c->t_first;
	printf("%s: %s: %ld reports, %ld frames (%.1f Hz), first seq %u, %ld gaps, %ld bad%s%s\n", prog,
	       what, c->reports, c->frames, dt > 0 ? (c->frames - 1) / dt : 0.0, c->first_seq, c->gaps,
	       c->bad, c->bad ? ": " : "", c->bad ? c->why : "");
	return c->bad == 0 && c->gaps <= O.max_gaps && c->reports >= O.reports ? 0 : 1;
}

static void check_ident(const uint8_t *r, int n, char *model, size_t cap)
{
	rt_hid_ident id;
	char why[200];
	if (n < 0 || rt_hid_parse_ident(r, (size_t)n, &id, why, sizeof why) < 0)
		fail("identification report (%d bytes): %s", n, n < 0 ? "none" : why);
	if (id.kind != RT_HID_KIND_SUIT || id.nodes == 0)
		fail("identification: kind %d, %d nodes", id.kind, id.nodes);
	snprintf(model, cap, "\"%s\" (v%d, %d nodes, %d anchors)", id.model, id.version, id.nodes,
		 id.anchors);
}

/* ------------------------------------------------------------------ hidapi */

static int cmd_read(void)
{
	if (hid_init())
		fail("hid_init failed");
	wchar_t wserial[128];
	if (O.serial)
		mbstowcs(wserial, O.serial, 128);
	char path[512] = "";
	double t_end = now_s() + O.timeout_ms / 1000.0;
	struct hid_device_info *info = NULL, *d;
	char strings[512] = "";
	while (!path[0]) {
		info = hid_enumerate(O.vid, O.pid);
		for (d = info; d; d = d->next) {
			if (O.serial && (!d->serial_number || wcscmp(d->serial_number, wserial)))
				continue;
			snprintf(path, sizeof path, "%s", d->path);
			snprintf(strings, sizeof strings, "manufacturer \"%ls\" product \"%ls\" serial \"%ls\"",
				 d->manufacturer_string ? d->manufacturer_string : L"",
				 d->product_string ? d->product_string : L"",
				 d->serial_number ? d->serial_number : L"");
#ifdef VM_LIBUSB
			/* the libusb backend reads the USB strings (iconv) */
			if (!d->manufacturer_string || !d->manufacturer_string[0] ||
			    !d->product_string || !d->product_string[0])
				fail("empty USB strings (%s): iconv/gconv missing?", strings);
#endif
			break;
		}
		hid_free_enumeration(info);
		if (!path[0]) {
			if (now_s() > t_end)
				fail("no hid device %04x:%04x serial %s", O.vid, O.pid,
				     O.serial ? O.serial : "(any)");
			usleep(100000);
		}
	}
	hid_device *h = hid_open_path(path);
	if (!h)
		fail("hid_open_path(%s) failed", path);
	char model[96] = "";
	if (O.feature) {
		uint8_t r[RT_HID_REPORT_LEN + 1] = {RT_HID_ID_IDENT};
		int n = hid_get_feature_report(h, r, sizeof r);
		if (n < 0)
			fail("hid_get_feature_report(0x03): %ls", hid_error(h));
		check_ident(r, n, model, sizeof model);
	}
	if (O.set_config) {
		uint8_t r[RT_HID_REPORT_LEN];
		rt_hid_config want = {.rate_hz = (uint16_t)O.set_config, .streaming = 1}, got;
		char why[200] = "";
		rt_hid_pack_config(&want, r, why, sizeof why);
		if (hid_send_feature_report(h, r, sizeof r) < 0)
			fail("hid_send_feature_report(0x04): %ls", hid_error(h));
		uint8_t g[RT_HID_REPORT_LEN + 1] = {RT_HID_ID_CONFIG};
		int n = hid_get_feature_report(h, g, sizeof g);
		if (n < 0 || rt_hid_parse_config(g, (size_t)n, &got, why, sizeof why) < 0 ||
		    got.rate_hz != want.rate_hz || !got.streaming)
			fail("configuration not taken (%d bytes back: %s)", n, why);
	}
	stream_check c = {0};
	t_end = now_s() + O.timeout_ms / 1000.0;
	while (c.reports < O.reports && now_s() < t_end) {
		uint8_t r[256];
		int n = hid_read_timeout(h, r, sizeof r, 500);
		if (n < 0)
			fail("hid_read_timeout: %ls (after %ld reports)", hid_error(h), c.reports);
		if (n > 0)
			check_report(&c, r, (size_t)n);
	}
	hid_close(h);
	hid_exit();
	printf("%s: %s %s%s%s\n", prog, path, strings, model[0] ? ", identification " : "", model);
	return check_done(&c, "read");
}

#ifndef VM_LIBUSB
/* ----------------------------------------------------------- udev monitor */

static int cmd_monitor(void)
{
	struct udev *u = udev_new();
	struct udev_monitor *m = u ? udev_monitor_new_from_netlink(u, "udev") : NULL;
	if (!m || udev_monitor_filter_add_match_subsystem_devtype(m, O.subsystem, NULL) < 0 ||
	    udev_monitor_enable_receiving(m) < 0)
		fail("cannot set up a udev monitor");
	ready();
	char want[256], seen[512] = "";
	snprintf(want, sizeof want, "%s", O.expect);
	char *next = strtok(want, ",");
	double t_end = now_s() + O.timeout_ms / 1000.0;
	while (next) {
		int left = (int)((t_end - now_s()) * 1000);
		if (left <= 0)
			fail("timed out waiting for '%s' (seen:%s)", next, seen);
		struct pollfd p = {.fd = udev_monitor_get_fd(m), .events = POLLIN};
		if (poll(&p, 1, left) <= 0)
			continue;
		struct udev_device *d = udev_monitor_receive_device(m);
		if (!d)
			continue;
		const char *act = udev_device_get_action(d);
		size_t l = strlen(seen);
		snprintf(seen + l, sizeof seen - l, " %s %s", act, udev_device_get_sysname(d));
		if (act && !strcmp(act, next))
			next = strtok(NULL, ",");
		udev_device_unref(d);
	}
	printf("%s: monitor %s:%s\n", prog, O.subsystem, seen);
	udev_monitor_unref(m);
	udev_unref(u);
	return 0;
}
#else
/* ----------------------------------------------------------------- libusb */

static libusb_device_handle *open_usb(libusb_context *ctx, int *ifnum, int *ep_in, char *desc,
				      size_t cap)
{
	libusb_device **list;
	double t_end = now_s() + O.timeout_ms / 1000.0;
	for (;;) {
		ssize_t n = libusb_get_device_list(ctx, &list);
		for (ssize_t i = 0; i < n; i++) {
			struct libusb_device_descriptor dd;
			if (libusb_get_device_descriptor(list[i], &dd) || dd.idVendor != O.vid ||
			    dd.idProduct != O.pid)
				continue;
			libusb_device_handle *h;
			if (libusb_open(list[i], &h))
				continue;
			unsigned char ser[128] = "", prod[128] = "";
			if (dd.iSerialNumber)
				libusb_get_string_descriptor_ascii(h, dd.iSerialNumber, ser, sizeof ser);
			if (dd.iProduct)
				libusb_get_string_descriptor_ascii(h, dd.iProduct, prod, sizeof prod);
			struct libusb_config_descriptor *cd;
			int found = 0;
			if ((!O.serial || !strcmp((char *)ser, O.serial)) &&
			    !libusb_get_active_config_descriptor(list[i], &cd)) {
				for (int k = 0; k < cd->bNumInterfaces && !found; k++) {
					const struct libusb_interface_descriptor *id = &cd->interface[k].altsetting[0];
					if (id->bInterfaceClass != LIBUSB_CLASS_VENDOR_SPEC)
						continue;
					for (int e = 0; e < id->bNumEndpoints; e++) {
						const struct libusb_endpoint_descriptor *ed = &id->endpoint[e];
						if ((ed->bEndpointAddress & LIBUSB_ENDPOINT_IN) &&
						    (ed->bmAttributes & 3) == LIBUSB_TRANSFER_TYPE_INTERRUPT) {
							*ifnum = id->bInterfaceNumber;
							*ep_in = ed->bEndpointAddress;
							found = 1;
						}
					}
				}
				libusb_free_config_descriptor(cd);
			}
			if (found) {
				snprintf(desc, cap, "bus %d device %d, product \"%s\" serial \"%s\", interface %d endpoint 0x%02x",
					 libusb_get_bus_number(list[i]), libusb_get_device_address(list[i]),
					 prod, ser, *ifnum, *ep_in);
				libusb_free_device_list(list, 1);
				return h;
			}
			libusb_close(h);
		}
		if (n >= 0)
			libusb_free_device_list(list, 1);
		if (now_s() > t_end)
			fail("no vendor-class interface on %04x:%04x serial %s", O.vid, O.pid,
			     O.serial ? O.serial : "(any)");
		usleep(100000);
	}
}

static int cmd_vendor(void)
{
	libusb_context *ctx;
	if (libusb_init(&ctx))
		fail("libusb_init failed");
	int ifnum = -1, ep = -1;
	char desc[512];
	libusb_device_handle *h = open_usb(ctx, &ifnum, &ep, desc, sizeof desc);
	int r = libusb_claim_interface(h, ifnum);
	if (r)
		fail("claim interface %d: %s", ifnum, libusb_error_name(r));
	uint8_t id[RT_HID_REPORT_LEN];
	r = libusb_control_transfer(h, RT_HID_REQTYPE_IN, RT_HID_REQ_IDENT, 0, (uint16_t)ifnum, id,
				    sizeof id, 2000);
	if (r < 0)
		fail("vendor request 0x03: %s", libusb_error_name(r));
	char model[96];
	check_ident(id, r, model, sizeof model);
	stream_check c = {0};
	double t_end = now_s() + O.timeout_ms / 1000.0;
	while (c.reports < O.reports && now_s() < t_end) {
		uint8_t buf[RT_HID_REPORT_LEN];
		int got = 0;
		r = libusb_interrupt_transfer(h, (unsigned char)ep, buf, sizeof buf, &got, 500);
		if (r && r != LIBUSB_ERROR_TIMEOUT)
			fail("interrupt transfer: %s (after %ld reports)", libusb_error_name(r), c.reports);
		if (got > 0)
			check_report(&c, buf, (size_t)got);
	}
	libusb_release_interface(h, ifnum);
	libusb_close(h);
	libusb_exit(ctx);
	printf("%s: %s, identification %s\n", prog, desc, model);
	return check_done(&c, "vendor");
}

static char g_seen[512];
static char *g_next;

static int LIBUSB_CALL on_hotplug(libusb_context *ctx, libusb_device *dev, libusb_hotplug_event ev,
				  void *arg)
{
	(void)ctx;
	(void)arg;
	const char *name = ev == LIBUSB_HOTPLUG_EVENT_DEVICE_ARRIVED ? "arrived" : "left";
	size_t l = strlen(g_seen);
	snprintf(g_seen + l, sizeof g_seen - l, " %s(%d-%d)", name, libusb_get_bus_number(dev),
		 libusb_get_device_address(dev));
	if (g_next && !strcmp(g_next, name))
		g_next = strtok(NULL, ",");
	return 0;
}

static int cmd_hotplug(void)
{
	libusb_context *ctx;
	if (libusb_init(&ctx))
		fail("libusb_init failed");
	if (!libusb_has_capability(LIBUSB_CAP_HAS_HOTPLUG))
		fail("libusb has no hot-plug support here");
	char want[256];
	snprintf(want, sizeof want, "%s", O.expect);
	g_next = strtok(want, ",");
	libusb_hotplug_callback_handle cb;
	int r = libusb_hotplug_register_callback(
		ctx, LIBUSB_HOTPLUG_EVENT_DEVICE_ARRIVED | LIBUSB_HOTPLUG_EVENT_DEVICE_LEFT, 0, (int)O.vid,
		(int)O.pid, LIBUSB_HOTPLUG_MATCH_ANY, on_hotplug, NULL, &cb);
	if (r)
		fail("hotplug register: %s", libusb_error_name(r));
	ready();
	double t_end = now_s() + O.timeout_ms / 1000.0;
	while (g_next) {
		if (now_s() > t_end)
			fail("timed out waiting for '%s' (seen:%s)", g_next, g_seen);
		struct timeval tv = {0, 200000};
		libusb_handle_events_timeout_completed(ctx, &tv, NULL);
	}
	printf("%s: hotplug %04x:%04x:%s\n", prog, O.vid, O.pid, g_seen);
	libusb_exit(ctx);
	return 0;
}
#endif

static void usage(void)
{
	fprintf(stderr, "usage: %s read|monitor|vendor|hotplug [options] (see vm-probe.c)\n", prog);
	exit(2);
}

int main(int argc, char **argv)
{
	prog = strrchr(argv[0], '/') ? strrchr(argv[0], '/') + 1 : argv[0];
	setvbuf(stdout, NULL, _IOLBF, 0);
	if (argc < 2)
		usage();
	const char *cmd = argv[1];
	for (int i = 2; i < argc; i++) {
		const char *a = argv[i];
		if (!strcmp(a, "--feature")) {
			O.feature = 1;
			continue;
		}
		if (i + 1 >= argc)
			usage();
		const char *v = argv[++i];
		if (!strcmp(a, "--vid"))
			O.vid = (unsigned)strtoul(v, NULL, 16);
		else if (!strcmp(a, "--pid"))
			O.pid = (unsigned)strtoul(v, NULL, 16);
		else if (!strcmp(a, "--serial"))
			O.serial = v;
		else if (!strcmp(a, "--reports"))
			O.reports = atol(v);
		else if (!strcmp(a, "--set-config"))
			O.set_config = atoi(v);
		else if (!strcmp(a, "--max-gaps"))
			O.max_gaps = atol(v);
		else if (!strcmp(a, "--timeout-ms"))
			O.timeout_ms = atoi(v);
		else if (!strcmp(a, "--expect"))
			O.expect = v;
		else if (!strcmp(a, "--subsystem"))
			O.subsystem = v;
		else if (!strcmp(a, "--ready"))
			O.ready = v;
		else
			usage();
	}
	if (!strcmp(cmd, "read"))
		return cmd_read();
#ifdef VM_LIBUSB
	if (!strcmp(cmd, "vendor"))
		return cmd_vendor();
	if (!strcmp(cmd, "hotplug") && O.expect)
		return cmd_hotplug();
#else
	if (!strcmp(cmd, "monitor") && O.expect && O.subsystem)
		return cmd_monitor();
#endif
	usage();
}
