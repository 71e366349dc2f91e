/* retargetd: input adapters — every way frames come in.
 *
 * An input adapter turns what a source sends (UDP datagrams, HID reports,
 * USB transfers, ...) into calls of the stream API (rd_stream.h): create or
 * re-announce a stream with its wearer skeleton, hand it positions or
 * distances. It never solves and never publishes: the streams do that
 * (rd_streams_solve_pending, after each loop wakeup), whoever fed them.
 *
 * The adapters are listed in one table (rd_inputs.c); the daemon opens
 * them in its order at start, and calls each one's members from the event
 * loop's thread only. Adding one: a file with its rd_input_ops and a line
 * in that table. Nothing else (streams, loop, control, publishers) changes.
 */
#ifndef RD_INPUT_H
#define RD_INPUT_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include "rt_error.h"

struct rd_daemon;
struct rd_config;

typedef struct rd_input_ops {
	/* Its name in logs ("udp", "devices"). */
	const char *name;
	/* Bytes of state the daemon allocates for it (zeroed, freed after
	 * close); self below points to it. */
	size_t size;
	/* Required. Start with the configuration given (cfg: the whole file;
	 * the adapter reads its own section(s) from it: [daemon] listen for
	 * "udp", [devices] and [device NAME] for "devices"). The descriptors it
	 * wants polled are registered here (and later, as its devices come and
	 * go) with rd_loop_add(&d->loop, fd, events, fn, self): fn is what it
	 * does when one is readable, and runs in the loop's thread. Returns 0,
	 * or a negative rt_status with err: the daemon does not start (a socket
	 * that cannot be bound). What can come later (a device not plugged in
	 * yet) is not an error. */
	int (*open)(void *self, struct rd_daemon *d, const struct rd_config *cfg, rt_err *err);
	/* Required. Stop: unregister and close every descriptor, release
	 * every thread and buffer. Called once, also after a failed open. */
	void (*close)(void *self);
	/* Optional. SIGHUP: the new configuration, already checked (by
	 * prepare, when the adapter has one). What cannot change while running
	 * is logged and kept. */
	void (*reload)(void *self, const struct rd_config *cfg);
	/* Optional. Check (and load what it needs for) cfg before a reload is
	 * applied: 0, or a negative rt_status with err, and then nothing of
	 * the reload is applied. */
	int (*prepare)(void *self, const struct rd_config *cfg, rt_err *err);
	/* Optional. Housekeeping, every RD_TICK_MS. */
	void (*tick)(void *self, int64_t now);
	/* Optional. Its part of `retargetctl status` (counters = 0) or of
	 * `retargetctl counters` (1, "name value" lines). part RD_REPORT_HEAD
	 * comes after the daemon's first lines, RD_REPORT_TAIL at the end. */
	void (*report)(void *self, FILE *f, int part, int counters);
	/* Optional. What it dropped before a stream saw it (systemd STATUS=). */
	uint64_t (*dropped)(void *self);
	/* Optional. Where it listens ("127.0.0.1:7650"), for the start log
	 * line and the status header; NULL: nowhere. */
	const char *(*endpoint)(void *self);
} rd_input_ops;

/* The table (rd_inputs.c), NULL-terminated. */
extern const rd_input_ops *const rd_inputs[];

#endif
