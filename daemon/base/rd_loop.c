#include "rd_loop.h"

#include <errno.h>
#include <signal.h>
#include <string.h>
#include <sys/epoll.h>
#include <sys/signalfd.h>
#include <sys/timerfd.h>
#include <unistd.h>

#include "rt_solver.h" /* rt_now_ns */

/* The signalfd's own slot: not in the handler table. */
#define SIG_TAG ((void *)&sig_tag)
static const int sig_tag;

int rd_loop_init(rd_loop *l, rd_signal_fn on_signal, void *ctx, rt_err *err)
{
	memset(l, 0, sizeof *l);
	l->epfd = l->sigfd = -1;
	for (int i = 0; i < RD_LOOP_MAX; i++)
		l->slot[i].fd = -1;
	l->on_signal = on_signal;
	l->sig_ctx = ctx;

	signal(SIGPIPE, SIG_IGN);
	sigset_t m;
	sigemptyset(&m);
	sigaddset(&m, SIGTERM);
	sigaddset(&m, SIGINT);
	sigaddset(&m, SIGHUP);
	if (sigprocmask(SIG_BLOCK, &m, NULL))
		return rt_err_set(err, RT_ERR_IO, "sigprocmask: %s", strerror(errno));
	l->epfd = epoll_create1(EPOLL_CLOEXEC);
	if (l->epfd < 0)
		return rt_err_set(err, RT_ERR_IO, "epoll_create1: %s", strerror(errno));
	l->sigfd = signalfd(-1, &m, SFD_NONBLOCK | SFD_CLOEXEC);
	if (l->sigfd < 0) {
		rd_loop_free(l);
		return rt_err_set(err, RT_ERR_IO, "signalfd: %s", strerror(errno));
	}
	struct epoll_event ev = {.events = EPOLLIN, .data.ptr = SIG_TAG};
	if (epoll_ctl(l->epfd, EPOLL_CTL_ADD, l->sigfd, &ev)) {
		rd_loop_free(l);
		return rt_err_set(err, RT_ERR_IO, "epoll_ctl: %s", strerror(errno));
	}
	return 0;
}

void rd_loop_free(rd_loop *l)
{
	if (l->sigfd >= 0)
		close(l->sigfd);
	if (l->epfd >= 0)
		close(l->epfd);
	l->sigfd = l->epfd = -1;
}

int rd_loop_add(rd_loop *l, int fd, uint32_t events, rd_loop_fn fn, void *ctx, rt_err *err)
{
	rd_loop_slot *s = NULL;
	for (int i = 0; i < RD_LOOP_MAX && !s; i++)
		if (l->slot[i].fd < 0)
			s = &l->slot[i];
	if (!s)
		return rt_err_set(err, RT_ERR_LIMIT, "event loop: more than %d descriptors",
				  RD_LOOP_MAX);
	struct epoll_event ev = {.events = events, .data.ptr = s};
	if (epoll_ctl(l->epfd, EPOLL_CTL_ADD, fd, &ev))
		return rt_err_set(err, RT_ERR_IO, "epoll_ctl: %s", strerror(errno));
	s->fd = fd;
	s->fn = fn;
	s->ctx = ctx;
	return 0;
}

static rd_loop_slot *find(rd_loop *l, int fd)
{
	for (int i = 0; i < RD_LOOP_MAX; i++)
		if (l->slot[i].fd == fd)
			return &l->slot[i];
	return NULL;
}

int rd_loop_mod(rd_loop *l, int fd, uint32_t events)
{
	rd_loop_slot *s = find(l, fd);
	if (!s)
		return -1;
	struct epoll_event ev = {.events = events, .data.ptr = s};
	return epoll_ctl(l->epfd, EPOLL_CTL_MOD, fd, &ev);
}

void rd_loop_del(rd_loop *l, int fd)
{
	rd_loop_slot *s = find(l, fd);
	if (!s)
		return;
	epoll_ctl(l->epfd, EPOLL_CTL_DEL, fd, NULL);
	/* A slot freed while this wakeup's events are being handled must not
	 * run its stale event: rd_loop_run checks fd >= 0. A slot freed and
	 * taken again in the same wakeup may see the old descriptor's event
	 * once; every handler is non-blocking and treats EAGAIN as "nothing
	 * yet", so that costs one empty read. */
	s->fd = -1;
}

int rd_loop_timer(rd_loop *l, int period_ms, rd_loop_fn fn, void *ctx, rt_err *err)
{
	int fd = timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC);
	if (fd < 0)
		return rt_err_set(err, RT_ERR_IO, "timerfd_create: %s", strerror(errno));
	struct itimerspec it;
	it.it_interval.tv_sec = period_ms / 1000;
	it.it_interval.tv_nsec = (long)(period_ms % 1000) * 1000000;
	it.it_value = it.it_interval;
	if (timerfd_settime(fd, 0, &it, NULL)) {
		close(fd);
		return rt_err_set(err, RT_ERR_IO, "timerfd_settime: %s", strerror(errno));
	}
	int rc = rd_loop_add(l, fd, EPOLLIN, fn, ctx, err);
	if (rc) {
		close(fd);
		return rc;
	}
	return fd;
}

static void drain_signals(rd_loop *l)
{
	struct signalfd_siginfo si;
	while (read(l->sigfd, &si, sizeof si) == (ssize_t)sizeof si)
		if (l->on_signal)
			l->on_signal(l->sig_ctx, (int)si.ssi_signo);
}

int rd_loop_run(rd_loop *l, void (*idle)(void *), void *idle_ctx)
{
	struct epoll_event ev[RD_LOOP_MAX + 1];
	int64_t last = 0;
	while (!l->stop) {
		int spin = l->spin_ns > 0 && rt_now_ns() - last < l->spin_ns;
		int n = epoll_wait(l->epfd, ev, RD_LOOP_MAX + 1, spin ? 0 : -1);
		if (n < 0) {
			if (errno == EINTR)
				continue;
			return -1;
		}
		if (n == 0)
			continue; /* spinning */
		if (l->spin_ns > 0)
			last = rt_now_ns();
		for (int i = 0; i < n && !l->stop; i++) {
			if (ev[i].data.ptr == SIG_TAG) {
				drain_signals(l);
				continue;
			}
			rd_loop_slot *s = ev[i].data.ptr;
			if (s->fd >= 0)
				s->fn(s->ctx, s->fd, ev[i].events);
		}
		if (idle && !l->stop)
			idle(idle_ctx);
	}
	return 0;
}

void rd_loop_stop(rd_loop *l) { l->stop = 1; }
