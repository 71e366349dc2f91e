/* retargetd: publishers — every way a pose goes out.
 *
 * A publisher gets two things from the streams: "stream s has a new target
 * skeleton" and "here is stream s's pose of frame seq". It decides who
 * gets them (its subscribers, its connections, a file) and how they are
 * encoded; the streams know nothing of sockets or formats. Poses are read
 * from the stream (rd_stream.h: out_rot, out_pos, out_root, last, in the
 * stream's units and axes) during the call only.
 *
 * The publishers are listed in one table (rd_outputs.c); the daemon opens
 * them in its order at start, and calls each one's members from the event
 * loop's thread only. Adding one: a file with its rd_output_ops and a line
 * in that table. Nothing else (streams, loop, control, inputs) changes.
 */
#ifndef RD_OUTPUT_H
#define RD_OUTPUT_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include "rt_error.h"

struct rd_daemon;
struct rd_config;
struct rd_stream;

typedef struct rd_output_ops {
	/* Its name in logs ("udp"). */
	const char *name;
	/* Bytes of state the daemon allocates for it (zeroed, freed after
	 * close). */
	size_t size;
	/* Required. Start with the configuration given (cfg: the whole file;
	 * it reads its own keys). Descriptors it wants polled are registered
	 * with rd_loop_add(&d->loop, fd, events, fn, self), as for inputs. 0,
	 * or a negative rt_status with err: the daemon does not start. */
	int (*open)(void *self, struct rd_daemon *d, const struct rd_config *cfg, rt_err *err);
	/* Required. Stop and release everything; called once, also after a
	 * failed open. */
	void (*close)(void *self);
	/* Optional. SIGHUP: the new configuration. */
	void (*reload)(void *self, const struct rd_config *cfg);
	/* Optional. Housekeeping, every RD_TICK_MS. */
	void (*tick)(void *self, int64_t now);
	/* Required. Stream s got a new target skeleton (s->rigged: s->rig.tgt,
	 * s->tgt_has_end, s->tgt_end, s->tgt_hash, new s->tgt_gen), or lost
	 * it (!s->rigged). Called before the first pose with it. */
	void (*stream_changed)(void *self, struct rd_stream *s);
	/* Required. Publish s's newest pose (frame seq, captured at
	 * capture_ns on the source's clock, received at rx_ns). On the hot
	 * path: no allocation, no blocking; anything queued is sent before it
	 * returns (the latency is measured right after). Returns the number
	 * of receivers it went to. */
	int (*publish)(void *self, struct rd_stream *s, uint64_t seq, int64_t capture_ns,
	               int64_t rx_ns);
	/* Optional. How many receivers get stream s now (status); s NULL:
	 * how many it has in all (systemd STATUS=). */
	int (*receivers)(void *self, const struct rd_stream *s);
	/* Optional. Its part of `retargetctl status` / `counters` (see
	 * rd_input.h: RD_REPORT_HEAD, RD_REPORT_TAIL). */
	void (*report)(void *self, FILE *f, int part, int counters);
} rd_output_ops;

/* The table (rd_outputs.c), NULL-terminated. */
extern const rd_output_ops *const rd_outputs[];

/* For the streams: every open publisher in turn. */
void rd_outputs_stream_changed(struct rd_daemon *d, struct rd_stream *s);
/* Returns the receivers it went to, in all. */
int rd_outputs_publish(struct rd_daemon *d, struct rd_stream *s, uint64_t seq, int64_t capture_ns,
                       int64_t rx_ns);
/* s NULL: every receiver of every publisher. */
int rd_outputs_receivers(struct rd_daemon *d, const struct rd_stream *s);

#endif
