/* retargetd: the daemon's shared state — what every part of the pipeline
 * may read: the configuration and profiles, the event loop, the stream
 * table, the open input adapters and publishers.
 *
 *   inputs/     input adapters (rd_input.h): UDP protocol, sensor devices
 *   streams/    the streams (rd_stream.h): announcements, mailboxes,
 *               solving, retiring; they know streams and poses, not sockets
 *   outputs/    publishers (rd_output.h): UDP subscribers
 *   control/    the control socket and `retargetctl status`
 *   config/     settings, the config file, profiles
 *   udp/        the UDP socket shared by the UDP input and publisher
 *   base/       event loop, logs, histograms, the lock-free ring
 *   rd_daemon.c start, reload (SIGHUP), housekeeping, stop
 *
 * Single-threaded (but for the hidraw readers, inputs/devices/): one event
 * loop (rd_loop.c) runs everything, so nothing is locked, and a solve can
 * never be interrupted by, or wait for, another part of the daemon. Per
 * loop wakeup the ready inputs are read (UDP: recvmmsg batches of
 * RD_BATCH, up to RD_DRAIN_BATCHES of them) and then the newest pending
 * frame of each stream is solved, oldest first (rd_streams_solve_pending):
 * however fast frames come in, a stream costs at most one solve per
 * wakeup, and a stream whose frames come faster than they are solved drops
 * the older ones (counted "overrun") instead of queueing them.
 *
 * Memory: everything a frame touches is allocated when its stream is
 * announced (or at start); the receive, solve and publish path allocates
 * nothing.
 */
#ifndef RD_HOST_H
#define RD_HOST_H

#include <stdint.h>

#include "rd_config.h"
#include "rd_hist.h"
#include "rd_log.h"
#include "rd_loop.h"
#include "rd_profile.h"

#define RD_TICK_MS      100 /* housekeeping period */
#define RD_CTL_MAX      8   /* concurrent control connections */
#define RD_MAX_ADAPTERS 8   /* input adapters, and publishers, at most */
#define RD_MAX_SHARED   4   /* rd_host_shared slots */

/* The two parts of an adapter's report (rd_input_ops.report). */
enum { RD_REPORT_HEAD = 0, RD_REPORT_TAIL = 1 };

struct rd_stream;
struct rd_input_ops;
struct rd_output_ops;

typedef struct rd_ctl {
	int fd; /* -1: free */
	int64_t since_ns;
	char in[256];
	size_t nin;
	char *out;
	size_t nout, off;
} rd_ctl;

/* An open adapter: its table entry and its state. */
typedef struct rd_input_inst {
	const struct rd_input_ops *ops;
	void *self;
} rd_input_inst;
typedef struct rd_output_inst {
	const struct rd_output_ops *ops;
	void *self;
	/* what its publish calls take (rd_outputs_publish), in 0.1 us units:
	 * `retargetctl counters` output.NAME.publish_us_p50 / _p99 */
	rd_hist publish_hist;
	uint64_t publishes;
} rd_output_inst;

typedef struct rd_daemon {
	rd_cli cli;
	rd_config cfg;
	rd_profiles profiles;
	rd_loop loop;
	int ctl_fd, tick_fd;
	int64_t start_ns;
	int stopping;

	/* systemd (libsystemd; all of it is a no-op without NOTIFY_SOCKET) */
	int notify;       /* NOTIFY_SOCKET was set at start */
	int wd_fd;        /* watchdog timerfd, -1: no watchdog */
	uint64_t wd_usec; /* WatchdogSec as sd_watchdog_enabled gave it */
	uint64_t wd_pings;
	int64_t status_ns; /* last STATUS= */
	int reload_refused; /* the last reload was refused: STATUS= says why */
	rt_err reload_err;
	/* rd_daemon_reload, for the control socket's "reload" (set by
	 * rd_daemon_init, so control/ need not include rd_daemon.h) */
	int (*reload)(struct rd_daemon *d, rt_err *err);

	/* the streams (rd_stream.c) */
	int max_streams; /* fixed at start: sized arrays depend on it */
	struct rd_stream **streams;
	int nstreams;
	uint64_t gen_counter;
	uint64_t streams_retired, streams_full, reloads;
	rd_ratelimit rl_stream;

	/* the pipeline's ends, in the tables' order */
	int ninputs, noutputs;
	rd_input_inst in[RD_MAX_ADAPTERS];
	rd_output_inst out[RD_MAX_ADAPTERS];

	/* state two adapters share (the UDP socket): rd_host_shared */
	struct {
		const char *name;
		void *p;
		void (*release)(void *p);
	} shared[RD_MAX_SHARED];

	rd_ctl ctl[RD_CTL_MAX];
} rd_daemon;

/* The state adapters share, by name: made by the first caller (make:
 * 0 and *out, or a negative rt_status with err), then the same pointer for
 * every later caller; released (release(p)) when the daemon stops, after
 * every adapter is closed. 0 and *out, or make's error. */
int rd_host_shared(rd_daemon *d, const char *name,
                   int (*make)(rd_daemon *d, void **out, rt_err *err), void (*release)(void *p),
                   void **out, rt_err *err);
/* Release every shared state (rd_daemon_free). */
void rd_host_release(rd_daemon *d);

#endif
