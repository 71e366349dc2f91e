/* retargetd: the vendor-class USB backend — devices whose interface class
 * is 0xFF (proto/HID.md section 5) through libusb-1.0, entirely
 * asynchronous and in the event loop's thread.
 *
 * libusb's descriptors (its event fd, its timerfd, one usbfs fd per open
 * device) are watched by the loop (libusb_set_pollfd_notifiers); when one
 * is ready the loop calls libusb_handle_events_timeout_completed with a
 * zero timeout, which runs the transfer and hot-plug callbacks right there.
 * Each device keeps RD_USB_XFERS interrupt IN transfers in flight (one
 * report each: a 64-byte buffer, or the endpoint's packet size if larger,
 * so a full packet completes a transfer and a longer report is seen at
 * its length), resubmitted from their callback; identification is an
 * asynchronous vendor control request. Nothing here blocks: a device is
 * found in libusb's device list, its serial number is read from sysfs (not
 * from the device), opened, its interface claimed, and its transfers
 * submitted.
 *
 * Closing cancels the transfers; the handle is released once every one of
 * them has come back (reap, after event handling: never inside a callback).
 * Hot-plug callbacks (arrived, left) only ask for a scan.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <sys/time.h>

#include <libusb.h>

#include "rd_device.h"
#include "rd_loop.h"
#include "rt_solver.h" /* rt_now_ns */

#define RD_USB_XFERS           4
#define RD_USB_CTRL_TIMEOUT_MS 1000
#define RD_USB_STOP_WAIT_NS    (2LL * 1000000000)

typedef struct usb_state {
	libusb_context *ctx;
	libusb_hotplug_callback_handle hp;
	int has_hp;
	int timeouts_by_fd; /* libusb's timeouts are on a timerfd it gave us */
	int loop_failed;
} usb_state;

typedef struct usb_dev {
	libusb_device_handle *h;
	int iface, claimed;
	unsigned char ep;
	size_t buflen;
	struct libusb_transfer *xfer[RD_USB_XFERS];
	struct libusb_transfer *ctrl;
	int ctrl_stage; /* 0 identification, 1 configuration */
	int inflight;
	int closing, done;
	unsigned char *bufs;
	unsigned char ctrl_buf[LIBUSB_CONTROL_SETUP_SIZE + RT_HID_REPORT_LEN];
	rd_dev *dev;
	rd_devices *m;
} usb_dev;

static const char *xfer_status(enum libusb_transfer_status s)
{
	switch (s) {
	case LIBUSB_TRANSFER_COMPLETED: return "completed";
	case LIBUSB_TRANSFER_ERROR: return "transfer error";
	case LIBUSB_TRANSFER_TIMED_OUT: return "timed out";
	case LIBUSB_TRANSFER_CANCELLED: return "cancelled";
	case LIBUSB_TRANSFER_STALL: return "stalled";
	case LIBUSB_TRANSFER_NO_DEVICE: return "unplugged";
	case LIBUSB_TRANSFER_OVERFLOW: return "overflow";
	}
	return "?";
}

/* ------------------------------------------------------- loop plumbing */

static void on_usb_fd(void *ctx, int fd, uint32_t events);
static void usb_free_dev(usb_dev *u);

static void fd_added(int fd, short events, void *user)
{
	rd_devices *m = user;
	usb_state *st = m->usb;
	rt_err e;
	/* POLLIN / POLLOUT have the values of EPOLLIN / EPOLLOUT */
	if (rd_loop_add(m->loop, fd, (uint32_t)events, on_usb_fd, m, &e)) {
		if (st)
			st->loop_failed = 1;
		rd_log(RD_LOG_ERR, "devices: libusb descriptor %d: %s", fd, e.msg);
	}
}

static void fd_removed(int fd, void *user)
{
	rd_devices *m = user;
	rd_loop_del(m->loop, fd);
}

/* Release every device whose transfers have all come back. */
static void reap(rd_devices *m)
{
	rd_dev *devs[2 * RD_MAX_DEVICES];
	int nd = 0;
	rd_dev *d;
	for (int i = 0; (d = rd_devices_each(m, &i)) && nd < 2 * RD_MAX_DEVICES;)
		if (d->be == &rd_backend_usb && d->bdata && ((usb_dev *)d->bdata)->done)
			devs[nd++] = d;
	for (int i = 0; i < nd; i++) {
		usb_free_dev(devs[i]->bdata);
		rd_dev_closed(m, devs[i]);
	}
}

static void handle_events(rd_devices *m)
{
	usb_state *st = m->usb;
	struct timeval tv = {0, 0};
	libusb_handle_events_timeout_completed(st->ctx, &tv, NULL);
	reap(m);
}

static void on_usb_fd(void *ctx, int fd, uint32_t events)
{
	rd_devices *m = ctx;
	(void)fd;
	(void)events;
	handle_events(m);
	rd_devices_run_pending(m);
}

static int on_hotplug(libusb_context *ctx, libusb_device *dev, libusb_hotplug_event ev, void *user)
{
	rd_devices *m = user;
	(void)ctx;
	struct libusb_device_descriptor dd;
	if (libusb_get_device_descriptor(dev, &dd) == 0 &&
	    rd_devices_wants(m, dd.idVendor, dd.idProduct))
		rd_log(RD_LOG_DEBUG, "usb: %04x:%04x %s", dd.idVendor, dd.idProduct,
		       ev == LIBUSB_HOTPLUG_EVENT_DEVICE_ARRIVED ? "arrived" : "left");
	m->hotplug_events++;
	m->scan_pending = 1; /* scanned after event handling, never in here */
	return 0;
}

/* ------------------------------------------------------------ transfers */

static void maybe_done(usb_dev *u)
{
	if (u->closing && u->inflight == 0)
		u->done = 1;
}

static void xfer_cb(struct libusb_transfer *t)
{
	usb_dev *u = t->user_data;
	u->inflight--;
	int64_t rx = rt_now_ns();
	if (u->closing) {
		maybe_done(u);
		return;
	}
	switch (t->status) {
	case LIBUSB_TRANSFER_COMPLETED:
		rd_dev_input(u->m, u->dev, t->buffer, (size_t)t->actual_length, rx);
		break;
	case LIBUSB_TRANSFER_OVERFLOW:
		/* the device sent more than the buffer: oversized, however much */
		rd_dev_input(u->m, u->dev, t->buffer, (size_t)t->length + 1, rx);
		break;
	default:
		rd_dev_lost(u->m, u->dev, xfer_status(t->status));
		maybe_done(u);
		return;
	}
	if (u->closing) { /* the report got the device dropped */
		maybe_done(u);
		return;
	}
	int rc = libusb_submit_transfer(t);
	if (rc == 0) {
		u->inflight++;
	} else {
		rd_dev_lost(u->m, u->dev, libusb_error_name(rc));
		maybe_done(u);
	}
}

static void ctrl_cb(struct libusb_transfer *t)
{
	usb_dev *u = t->user_data;
	u->inflight--;
	if (u->closing) {
		maybe_done(u);
		return;
	}
	rd_dev *dev = u->dev;
	if (u->ctrl_stage == 0) {
		if (t->status == LIBUSB_TRANSFER_COMPLETED)
			rd_dev_identified(u->m, dev, libusb_control_transfer_get_data(t),
			                  t->actual_length, NULL);
		else
			rd_dev_identified(u->m, dev, NULL, -1, xfer_status(t->status));
		if (dev->spec->def.rate_hz > 0 && dev->state == RD_DEV_OPEN) {
			rt_hid_config c = {.rate_hz = (uint16_t)dev->spec->def.rate_hz,
			                   .streaming = 1};
			libusb_fill_control_setup(u->ctrl_buf, RT_HID_REQTYPE_OUT,
			                          RT_HID_REQ_CONFIG, 0, (uint16_t)u->iface,
			                          RT_HID_REPORT_LEN);
			rt_hid_pack_config(&c, u->ctrl_buf + LIBUSB_CONTROL_SETUP_SIZE, NULL, 0);
			libusb_fill_control_transfer(t, u->h, u->ctrl_buf, ctrl_cb, u,
			                             RD_USB_CTRL_TIMEOUT_MS);
			u->ctrl_stage = 1;
			if (libusb_submit_transfer(t) == 0)
				u->inflight++;
		}
	} else if (t->status == LIBUSB_TRANSFER_COMPLETED) {
		rd_log(RD_LOG_INFO, "device %s: frame rate set to %d Hz", dev->spec->def.name,
		       dev->spec->def.rate_hz);
	} else {
		rd_log(RD_LOG_NOTICE,
		       "device %s: could not set its frame rate (vendor request 0x04: %s)",
		       dev->spec->def.name, xfer_status(t->status));
	}
	maybe_done(u);
}

/* ------------------------------------------------------------ backend */

static int usb_start(rd_devices *m, rt_err *err)
{
	usb_state *st = calloc(1, sizeof *st);
	if (!st)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	int rc = libusb_init(&st->ctx);
	if (rc) {
		free(st);
		return rt_err_set(err, RT_ERR_IO, "libusb_init: %s (%s)", libusb_error_name(rc),
		                  rc == LIBUSB_ERROR_OTHER ? "no usbfs: no USB on this machine?"
		                                           : libusb_strerror(rc));
	}
	m->usb = st;
	libusb_set_pollfd_notifiers(st->ctx, fd_added, fd_removed, m);
	const struct libusb_pollfd **pf = libusb_get_pollfds(st->ctx);
	for (int i = 0; pf && pf[i]; i++)
		fd_added(pf[i]->fd, pf[i]->events, m);
	libusb_free_pollfds(pf);
	st->timeouts_by_fd = libusb_pollfds_handle_timeouts(st->ctx);
	if (st->loop_failed) {
		m->usb = NULL;
		libusb_set_pollfd_notifiers(st->ctx, NULL, NULL, NULL);
		pf = libusb_get_pollfds(st->ctx);
		for (int i = 0; pf && pf[i]; i++)
			rd_loop_del(m->loop, pf[i]->fd);
		libusb_free_pollfds(pf);
		libusb_exit(st->ctx);
		free(st);
		return rt_err_set(err, RT_ERR_LIMIT,
		                  "libusb's descriptors do not fit the event loop");
	}
	if (libusb_has_capability(LIBUSB_CAP_HAS_HOTPLUG))
		st->has_hp =
		    libusb_hotplug_register_callback(
		        st->ctx,
		        LIBUSB_HOTPLUG_EVENT_DEVICE_ARRIVED | LIBUSB_HOTPLUG_EVENT_DEVICE_LEFT, 0,
		        LIBUSB_HOTPLUG_MATCH_ANY, LIBUSB_HOTPLUG_MATCH_ANY,
		        LIBUSB_HOTPLUG_MATCH_ANY, on_hotplug, m, &st->hp) == 0;
	return 0;
}

static void usb_close_dev(rd_devices *m, rd_dev *dev);

static void usb_stop(rd_devices *m)
{
	usb_state *st = m->usb;
	if (!st)
		return;
	rd_dev *d;
	for (int i = 0; (d = rd_devices_each(m, &i));)
		if (d->be == &rd_backend_usb && d->bdata) {
			d->state = RD_DEV_CLOSING;
			usb_close_dev(m, d);
		}
	int64_t until = rt_now_ns() + RD_USB_STOP_WAIT_NS;
	for (;;) {
		reap(m);
		int left = 0;
		for (int i = 0; (d = rd_devices_each(m, &i));)
			left += d->be == &rd_backend_usb && d->bdata;
		if (!left)
			break;
		if (rt_now_ns() > until) {
			rd_log(RD_LOG_ERR, "devices: %d USB devices did not finish closing", left);
			break;
		}
		struct timeval tv = {0, 50000};
		libusb_handle_events_timeout_completed(st->ctx, &tv, NULL);
	}
	if (st->has_hp)
		libusb_hotplug_deregister_callback(st->ctx, st->hp);
	libusb_set_pollfd_notifiers(st->ctx, NULL, NULL, NULL);
	const struct libusb_pollfd **pf = libusb_get_pollfds(st->ctx);
	for (int i = 0; pf && pf[i]; i++)
		rd_loop_del(m->loop, pf[i]->fd);
	libusb_free_pollfds(pf);
	libusb_exit(st->ctx);
	free(st);
	m->usb = NULL;
}

static void usb_tick(rd_devices *m, int64_t now)
{
	usb_state *st = m->usb;
	(void)now;
	if (st && !st->timeouts_by_fd)
		handle_events(m); /* libusb's timeouts are not on a descriptor here */
	else if (st)
		reap(m);
}

/* The first interface of class 0xFF with an interrupt IN endpoint. */
static int vendor_interface(libusb_device *dev, int *iface, unsigned char *ep, size_t *maxpkt)
{
	struct libusb_config_descriptor *cfg;
	if (libusb_get_active_config_descriptor(dev, &cfg))
		return 0;
	int found = 0;
	for (int i = 0; i < cfg->bNumInterfaces && !found; i++) {
		if (cfg->interface[i].num_altsetting < 1)
			continue;
		const struct libusb_interface_descriptor *id = &cfg->interface[i].altsetting[0];
		if (id->bInterfaceClass != RT_HID_VENDOR_CLASS)
			continue;
		for (int k = 0; k < id->bNumEndpoints && !found; k++) {
			const struct libusb_endpoint_descriptor *e = &id->endpoint[k];
			if ((e->bmAttributes & 3) == LIBUSB_TRANSFER_TYPE_INTERRUPT &&
			    (e->bEndpointAddress & LIBUSB_ENDPOINT_IN)) {
				*iface = id->bInterfaceNumber;
				*ep = e->bEndpointAddress;
				*maxpkt = e->wMaxPacketSize & 0x7ff;
				found = 1;
			}
		}
	}
	libusb_free_config_descriptor(cfg);
	return found;
}

/* sysfs name of a USB device: "BUS-PORT.PORT..." */
static int sysfs_name(libusb_device *dev, char *out, size_t cap)
{
	uint8_t ports[8];
	int n = libusb_get_port_numbers(dev, ports, (int)sizeof ports);
	if (n <= 0)
		return -1; /* a root hub */
	int off = snprintf(out, cap, "%u-", libusb_get_bus_number(dev));
	for (int i = 0; i < n && off > 0 && (size_t)off < cap; i++)
		off += snprintf(out + off, cap - (size_t)off, i ? ".%u" : "%u", ports[i]);
	return 0;
}

/* The serial number as the kernel read it at enumeration (no request to
 * the device). */
static void sysfs_serial(const char *name, char *out, size_t cap)
{
	char p[300];
	out[0] = 0;
	snprintf(p, sizeof p, "/sys/bus/usb/devices/%s/serial", name);
	FILE *f = fopen(p, "re");
	if (!f)
		return;
	if (fgets(out, (int)cap, f)) {
		size_t l = strcspn(out, "\r\n");
		out[l] = 0;
		for (size_t i = 0; i < l; i++)
			if ((unsigned char)out[i] < 0x20 || (unsigned char)out[i] > 0x7e)
				out[i] = '?';
	}
	fclose(f);
}

static void usb_scan(rd_devices *m)
{
	usb_state *st = m->usb;
	libusb_device **list;
	ssize_t n = libusb_get_device_list(st->ctx, &list);
	if (n < 0)
		return;
	for (ssize_t i = 0; i < n; i++) {
		struct libusb_device_descriptor dd;
		if (libusb_get_device_descriptor(list[i], &dd) ||
		    !rd_devices_wants(m, dd.idVendor, dd.idProduct))
			continue;
		int iface;
		unsigned char ep;
		size_t maxpkt;
		char name[64];
		if (!vendor_interface(list[i], &iface, &ep, &maxpkt) ||
		    sysfs_name(list[i], name, sizeof name))
			continue;
		rd_found f;
		memset(&f, 0, sizeof f);
		f.be = &rd_backend_usb;
		f.vid = dd.idVendor;
		f.pid = dd.idProduct;
		f.handle = list[i];
		sysfs_serial(name, f.serial, sizeof f.serial);
		snprintf(f.path, sizeof f.path, "usb:%s interface %d", name, iface);
		/* the address is new each time the device is plugged in */
		snprintf(f.id, sizeof f.id, "usb:%s@%u:%d", name,
		         libusb_get_device_address(list[i]), iface);
		rd_devices_found(m, &f);
	}
	libusb_free_device_list(list, 1);
}

static void usb_free_dev(usb_dev *u)
{
	for (int k = 0; k < RD_USB_XFERS; k++)
		libusb_free_transfer(u->xfer[k]);
	libusb_free_transfer(u->ctrl);
	if (u->claimed)
		libusb_release_interface(u->h, u->iface);
	if (u->h)
		libusb_close(u->h);
	free(u->bufs);
	free(u);
}

static int usb_open_dev(rd_devices *m, rd_dev *dev, const rd_found *f, rt_err *err)
{
	libusb_device *ld = f->handle;
	usb_dev *u = calloc(1, sizeof *u);
	if (!u)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	u->m = m;
	u->dev = dev;
	size_t maxpkt;
	if (!vendor_interface(ld, &u->iface, &u->ep, &maxpkt)) {
		free(u);
		return rt_err_set(err, RT_ERR_IO, "%s: no vendor interface", f->path);
	}
	int rc = libusb_open(ld, &u->h);
	if (rc) {
		free(u);
		return rt_err_set(
		    err, RT_ERR_IO, "%s: libusb_open: %s%s", f->path, libusb_error_name(rc),
		    rc == LIBUSB_ERROR_ACCESS
		        ? " (the udev rule 70-retargetd.rules gives it to group "
		          "retargetd: is the rule installed for this VID:PID, and the "
		          "daemon in the group?)"
		        : "");
	}
	libusb_set_auto_detach_kernel_driver(u->h, 1);
	if ((rc = libusb_claim_interface(u->h, u->iface))) {
		int iface = u->iface;
		usb_free_dev(u);
		return rt_err_set(err, RT_ERR_IO, "%s: claiming interface %d: %s", f->path,
		                  iface, libusb_error_name(rc));
	}
	u->claimed = 1;
	u->buflen = maxpkt > RT_HID_REPORT_LEN ? maxpkt : RT_HID_REPORT_LEN;
	u->bufs = calloc(RD_USB_XFERS, u->buflen);
	u->ctrl = libusb_alloc_transfer(0);
	for (int k = 0; k < RD_USB_XFERS; k++)
		u->xfer[k] = libusb_alloc_transfer(0);
	for (int k = 0; k < RD_USB_XFERS && u->bufs && u->ctrl; k++)
		if (!u->xfer[k]) {
			free(u->bufs);
			u->bufs = NULL;
		}
	if (!u->bufs || !u->ctrl) {
		usb_free_dev(u);
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	}
	for (int k = 0; k < RD_USB_XFERS; k++) {
		libusb_fill_interrupt_transfer(u->xfer[k], u->h, u->ep,
		                               u->bufs + (size_t)k * u->buflen, (int)u->buflen,
		                               xfer_cb, u, 0);
		if ((rc = libusb_submit_transfer(u->xfer[k])) == 0)
			u->inflight++;
		else if (k == 0) {
			usb_free_dev(u);
			return rt_err_set(err, RT_ERR_IO, "%s: submitting a transfer: %s", f->path,
			                  libusb_error_name(rc));
		}
	}
	dev->bdata = u;
	libusb_fill_control_setup(u->ctrl_buf, RT_HID_REQTYPE_IN, RT_HID_REQ_IDENT, 0,
	                          (uint16_t)u->iface, RT_HID_REPORT_LEN);
	libusb_fill_control_transfer(u->ctrl, u->h, u->ctrl_buf, ctrl_cb, u,
	                             RD_USB_CTRL_TIMEOUT_MS);
	if ((rc = libusb_submit_transfer(u->ctrl)) == 0)
		u->inflight++;
	else
		rd_dev_identified(m, dev, NULL, -1, libusb_error_name(rc));
	return 0;
}

static void usb_close_dev(rd_devices *m, rd_dev *dev)
{
	(void)m;
	usb_dev *u = dev->bdata;
	if (!u || u->closing)
		return;
	u->closing = 1;
	for (int k = 0; k < RD_USB_XFERS; k++)
		libusb_cancel_transfer(u->xfer[k]); /* NOT_FOUND when not in flight */
	libusb_cancel_transfer(u->ctrl);
	maybe_done(u); /* released by reap, after event handling */
}

const rd_dev_backend rd_backend_usb = {
    .name = "usb",
    .start = usb_start,
    .stop = usb_stop,
    .scan = usb_scan,
    .open = usb_open_dev,
    .close = usb_close_dev,
    .tick = usb_tick,
};
