/* retargetd: the event loop — epoll over a handful of descriptors, a
 * periodic timerfd for housekeeping and a signalfd for SIGTERM, SIGINT and
 * SIGHUP, so that signals arrive as ordinary events in the one thread and
 * no handler ever runs in the middle of a solve.
 *
 * Handlers are registered in a fixed table (RD_LOOP_MAX slots): the loop
 * never allocates.
 */
#ifndef RD_LOOP_H
#define RD_LOOP_H

#include <stdint.h>

#include "rt_error.h"

#define RD_LOOP_MAX 32

/* Called with the epoll event bits (EPOLLIN, ...) of fd. */
typedef void (*rd_loop_fn)(void *ctx, int fd, uint32_t events);
/* Called with the signal number (SIGTERM, SIGINT, SIGHUP). */
typedef void (*rd_signal_fn)(void *ctx, int signo);

typedef struct rd_loop_slot {
	int fd; /* -1: free */
	rd_loop_fn fn;
	void *ctx;
} rd_loop_slot;

typedef struct rd_loop {
	int epfd;
	int sigfd;
	int stop;
	int64_t spin_ns; /* poll this long after the last event before sleeping */
	rd_signal_fn on_signal;
	void *sig_ctx;
	rd_loop_slot slot[RD_LOOP_MAX];
} rd_loop;

/* Create the epoll instance and the signalfd; blocks SIGTERM, SIGINT,
 * SIGHUP (and ignores SIGPIPE: a control client that hangs up must not
 * kill the daemon). */
int rd_loop_init(rd_loop *l, rd_signal_fn on_signal, void *ctx, rt_err *err);
void rd_loop_free(rd_loop *l);

/* Watch fd (level-triggered) for events. */
int rd_loop_add(rd_loop *l, int fd, uint32_t events, rd_loop_fn fn, void *ctx, rt_err *err);
int rd_loop_mod(rd_loop *l, int fd, uint32_t events);
/* Stop watching fd (does not close it). */
void rd_loop_del(rd_loop *l, int fd);

/* A timerfd firing every period_ms; fn gets the timer's fd. Returns the
 * fd (>= 0) or a negative rt_status. */
int rd_loop_timer(rd_loop *l, int period_ms, rd_loop_fn fn, void *ctx, rt_err *err);

/* Run until rd_loop_stop. Every wakeup calls idle(ctx) after the ready
 * handlers (the daemon solves pending frames there). With spin_ns > 0 the
 * loop polls (epoll_wait with no timeout) for that long after the last
 * event before it blocks: a CPU spent on not being asleep when the next
 * frame comes, since waking a sleeping thread (and, on a virtual machine,
 * its virtual CPU) can take longer than the whole frame budget. Returns 0,
 * or -1 if epoll itself failed. */
int rd_loop_run(rd_loop *l, void (*idle)(void *), void *idle_ctx);
void rd_loop_stop(rd_loop *l);

#endif
