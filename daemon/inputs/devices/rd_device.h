/* retargetd: sensor devices — USB/HID suits and trackers speaking
 * proto/HID.md, each feeding one stream.
 *
 *   rd_devcfg.c  the [devices] and [device NAME] sections
 *   rd_device.c  the manager: wearer skeletons and layouts, matching
 *                devices to sections, the state of each device, reports
 *                to distances, the garbage rule, hot-plug scans, status
 *   rd_hid.c     backend: hidraw devices through hidapi, one reader
 *                thread each; the udev monitor (subsystem hidraw)
 *   rd_usb.c     backend: vendor-class (0xFF) devices through libusb,
 *                asynchronous transfers on libusb's pollfds in the loop;
 *                libusb hot-plug
 *
 * Threads. Everything runs in the event loop's thread but the hidraw
 * readers: hidapi has no descriptor to poll, so each hidraw device gets a
 * thread that blocks in hid_read_timeout (and in the identification
 * feature report, which can take the kernel's 5 s timeout when a device
 * does not answer) and hands every report to the loop through a lock-free
 * single-producer ring (rd_ring.h) and one eventfd shared by all readers.
 * No lock exists, so none is held across a solve; the ring's slots are
 * allocated when the device is opened, so a report costs no allocation.
 * A reader only reads: the loop parses, converts and decides, so a report
 * from hidraw and one from libusb (whose callbacks run in the loop) go
 * through the same function, rd_dev_input — which is what the unit tests
 * feed.
 *
 * A device's life (per [device] section, one device at a time):
 *
 *   idle --found by a scan, opened--> open --unplugged / read error--> closing
 *   open --garbage (rd_dev_input)--> closing, and its identity banned
 *   closing --backend released it (rd_dev_closed)--> idle, rescan
 *
 * Opening creates (or re-announces) the stream with a new session;
 * leaving "open" calls rd_stream_local_gone: the stream keeps its
 * subscribers and loses only the frames the device does not send. A banned
 * device is skipped by every scan until a scan no longer sees it
 * (unplugged: its identity — the HID device instance or the USB address —
 * changes when it is plugged in again).
 *
 * Scans run at start, on hot-plug events (udev hidraw add/remove, libusb
 * arrived/left), when a device closed, after SIGHUP, and every rescan_ms
 * when there are no hot-plug events (no udevd, or no udev monitor) and
 * there is something to look for (a section without its device, a banned
 * device that may have been unplugged).
 */
#ifndef RD_DEVICE_H
#define RD_DEVICE_H

#include <stddef.h>
#include <stdint.h>

#include "rd_devcfg.h"
#include "rd_log.h"
#include "rt_error.h"
#include "rt_hid.h"
#include "rt_retarget.h"
#include "rt_skeleton.h"
#include "rt_suit.h"

struct rd_daemon;
struct rd_loop;

/* The garbage rule: a device is closed and banned after RD_DEV_BAD_RUN
 * malformed reports in a row, or RD_DEV_BAD_WINDOW_MAX malformed among
 * its last RD_DEV_BAD_WINDOW reports. */
#define RD_DEV_BAD_RUN        8
#define RD_DEV_BAD_WINDOW     256
#define RD_DEV_BAD_WINDOW_MAX 32
/* a frame of positions: every pair of 64 nodes */
#define RD_DEV_MAX_MEAS    (RT_HID_MAX_NODES * (RT_HID_MAX_NODES - 1) / 2)
#define RD_DEV_MARKS       64 /* devices remembered (banned, failed to open, ignored) */
#define RD_DEV_ID_LEN      256
#define RD_DEV_TIME_WINDOW 256 /* reports per window of the clock-offset minimum */

/* ------------------------------------------------------ loaded sections */

/* A [device] section with its wearer skeleton and layout loaded. */
typedef struct rd_devspec {
	rd_device_def def;
	rt_skeleton wearer;
	rt_suit suit;        /* node i -> suit.node_joint[i]; anchors: wearer units and axes */
	double units_per_mm; /* wearer units per millimetre */
} rd_devspec;

typedef struct rd_devspecs {
	int enabled, rescan_ms;
	int n;
	rd_devspec *spec[RD_MAX_DEVICES]; /* each malloc'd */
} rd_devspecs;

/* Load every [device] section of c: the skeleton file, the nodes (the
 * default layout or the list), the anchors. Setup only (reads files).
 * Errors name the section and what was wrong. */
int rd_devices_prepare(rd_devspecs *out, const rd_devices_cfg *c, rt_err *err);
void rd_devspecs_free(rd_devspecs *s);

/* -------------------------------------------------- where frames go */

/* The manager's output: the daemon's local streams (rd_stream_local*),
 * or a test's recorder. */
typedef struct rd_devsink {
	void *ctx;
	/* create or re-announce the section's stream for a new session;
	 * NULL with err if refused */
	void *(*open)(void *ctx, const rd_devspec *spec, uint64_t session, rt_err *err);
	/* one batch of measurements (rd_stream_local_distances) */
	int (*distances)(void *ctx, void *stream, uint64_t seq, int64_t capture_ns, int64_t rx_ns,
	                 const rt_dist_meas *m, int n, int end_of_frame, rt_err *err);
	/* the device went away (rd_stream_local_gone) */
	void (*gone)(void *ctx, void *stream);
} rd_devsink;

/* ------------------------------------------------------------ devices */

typedef enum rd_dev_state {
	RD_DEV_IDLE = 0, /* no device (or not yet found) */
	RD_DEV_OPEN,     /* reading */
	RD_DEV_CLOSING,  /* the backend is releasing it */
} rd_dev_state;

typedef struct rd_devices rd_devices;
typedef struct rd_dev rd_dev;

/* A device a scan found. */
typedef struct rd_found {
	const struct rd_dev_backend *be;
	uint16_t vid, pid;
	char serial[RD_DEV_SERIAL_LEN]; /* "" if it has none */
	char path[RD_DEV_ID_LEN];       /* /dev/hidrawN, usb:BUS-PORTS (logs, status) */
	char id[RD_DEV_ID_LEN];         /* identity: new each time it is plugged in */
	void *handle;                   /* the backend's, valid during the scan */
} rd_found;

/* The transports. Every member runs in the loop's thread. */
typedef struct rd_dev_backend {
	const char *name; /* "hidraw", "usb" */
	/* Set up (library, hot-plug, descriptors in m->loop). 0, or < 0
	 * with err: the backend stays off and the others work. */
	int (*start)(rd_devices *m, rt_err *err);
	/* Close every device and release everything (shutdown: may block
	 * briefly; calls rd_dev_closed for each device). */
	void (*stop)(rd_devices *m);
	/* rd_devices_found for every present device of a configured VID:PID. */
	void (*scan)(rd_devices *m);
	/* Start reading f as dev (dev->state is set by the caller). */
	int (*open)(rd_devices *m, rd_dev *dev, const rd_found *f, rt_err *err);
	/* Stop reading; call rd_dev_closed once released (at once or later). */
	void (*close)(rd_devices *m, rd_dev *dev);
	/* Optional: periodic work (every daemon tick, RD_TICK_MS). */
	void (*tick)(rd_devices *m, int64_t now);
} rd_dev_backend;

extern const rd_dev_backend rd_backend_hidraw, rd_backend_usb;

typedef struct rd_devctr {
	uint64_t connects, disconnects, open_failures, banned;
	uint64_t reports, reports_dist, reports_pos, frames, measurements;
	uint64_t unmapped, refused, malformed, bad[RT_HID_STATUS_COUNT];
	uint64_t ring_full, identified;
} rd_devctr;

struct rd_dev {
	rd_devspec *spec; /* owned */
	int removed;      /* its section is gone (SIGHUP): freed once closed */
	rd_dev_state state;
	const rd_dev_backend *be;
	void *bdata; /* the backend's, while open or closing */
	uint16_t vid, pid;
	char serial[RD_DEV_SERIAL_LEN], path[RD_DEV_ID_LEN], id[RD_DEV_ID_LEN];
	void *stream;
	uint64_t session;
	int64_t since_ns, last_report_ns, closed_ns;
	char close_reason[200];

	/* identification (feature report 0x03) */
	int ident_state; /* 0 asked, 1 answered, -1 no (usable) answer */
	rt_hid_ident ident;

	/* input: sequence and clock */
	int have_seq;
	uint16_t last_seq16;
	uint64_t seq64;
	int have_time;
	uint32_t last_time_us;
	int64_t time_us64;         /* unwrapped device clock */
	int64_t off_prev, off_cur; /* receive - device, ns: window minima */
	int off_n, off_have_prev;
	/* a frame of positions being collected */
	int pos_open;
	uint64_t pos_seq, pos_have;
	int64_t pos_capture_ns, pos_rx_ns;
	double pos[RT_HID_MAX_NODES][3]; /* mm */
	int warned_unmapped;

	/* the garbage rule */
	int bad_run, bad_in_window, window_pos;
	uint64_t window[RD_DEV_BAD_WINDOW / 64];
	char last_bad[200];

	rd_devctr c; /* since start (every connection) */
	rt_dist_meas meas[RD_DEV_MAX_MEAS];
};

typedef struct rd_devmark {
	int used, seen;
	int banned; /* else: logged once (failed to open, or another section's) */
	char id[RD_DEV_ID_LEN];
	char path[RD_DEV_ID_LEN];
	char what[200];
} rd_devmark;

struct rd_devices {
	struct rd_loop *loop; /* NULL: no backend (tests) */
	rd_devsink sink;
	int enabled, rescan_ms;
	int started; /* backends started */
	int ndev;
	rd_dev *dev[RD_MAX_DEVICES];
	rd_dev *zombie[RD_MAX_DEVICES]; /* removed by SIGHUP, still closing */
	int nzombie;
	rd_devmark mark[RD_DEV_MARKS];
	int scan_pending;
	int64_t next_scan_ns;
	int hotplug; /* a udev monitor is listening (and udevd runs) */
	uint64_t scans, hotplug_events;
	rd_ratelimit rl;
	/* backends: the started ones, in scan order */
	const rd_dev_backend *be[4];
	int nbe;
	int hid_on, usb_on;
	char hid_off_why[200], usb_off_why[200];
	void *hid; /* rd_hid.c */
	void *usb; /* rd_usb.c */
};

/* ---------------------------------------------------- the manager */

/* Take specs (ownership), set the sink, and when loop is non-NULL start
 * the backends and scan. Never fails for want of a device or a backend:
 * what does not work is logged and the rest runs. */
int rd_devices_init(rd_devices *m, struct rd_loop *loop, const rd_devsink *sink, rd_devspecs *specs,
                    rt_err *err);
/* New sections after SIGHUP (ownership): unchanged sections keep their
 * device open; changed or removed ones are closed; then a scan. */
void rd_devices_apply(rd_devices *m, rd_devspecs *specs);
/* Periodic work (from the daemon's tick): rescans when due. */
void rd_devices_tick(rd_devices *m, int64_t now);
/* Close everything (shutdown). */
void rd_devices_free(rd_devices *m);
/* Scan now if one is pending (backends call it after their events). */
void rd_devices_run_pending(rd_devices *m);
/* Status ("status" = 0) or counters (1) lines, malloc'd. */
char *rd_devices_text(rd_devices *m, int counters);

/* For the backends. */
void rd_devices_found(rd_devices *m, const rd_found *f);
/* A report as read: buf holds min(len, RT_HID_REPORT_LEN) bytes (a report
 * longer than 64 bytes is oversized whatever it holds). */
void rd_dev_input(rd_devices *m, rd_dev *dev, const uint8_t *buf, size_t len, int64_t rx_ns);
/* The answer to feature report 0x03 (len < 0: none; why says why). */
void rd_dev_identified(rd_devices *m, rd_dev *dev, const uint8_t *buf, int len, const char *why);
/* The device is gone or failed (unplugged, read error): closes it. */
void rd_dev_lost(rd_devices *m, rd_dev *dev, const char *why);
/* The backend released dev. */
void rd_dev_closed(rd_devices *m, rd_dev *dev);
/* "VID:PID serial S at PATH" for logs. */
const char *rd_dev_describe(const rd_dev *dev, char *buf, size_t cap);
/* Every device, active sections' and zombies': for (i = 0; (d = rd_devices_each(m, &i));) */
rd_dev *rd_devices_each(rd_devices *m, int *i);
/* 1 if some section asks for vid:pid. */
int rd_devices_wants(const rd_devices *m, uint16_t vid, uint16_t pid);

/* The daemon's sink: rd_stream_local, rd_stream_local_distances,
 * rd_stream_local_gone on d. */
void rd_devices_daemon_sink(rd_devsink *sink, struct rd_daemon *d);

#endif
