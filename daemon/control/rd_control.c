/* retargetd: the control socket (a UNIX stream socket, for retargetctl).
 *
 * One request per connection: the client writes a command line ("status"
 * or "counters"), the daemon writes the answer and closes. Everything is
 * non-blocking and goes through the same event loop as the streams; a
 * report is built in one go (it is a snapshot) and written out as the
 * client reads it. A client that does not finish within 2 s is dropped, so
 * a stuck retargetctl cannot hold a slot.
 */
#include <errno.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include "rd_daemon.h"

#define CTL_TIMEOUT_NS (2 * 1000000000LL)

/* ------------------------------------------------------------ report */

typedef struct sbuf {
	char *p;
	size_t n, cap;
	int oom;
} sbuf;

static void sb_printf(sbuf *b, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void sb_printf(sbuf *b, const char *fmt, ...)
{
	if (b->oom)
		return;
	for (;;) {
		va_list ap;
		va_start(ap, fmt);
		int w = vsnprintf(b->p + b->n, b->cap - b->n, fmt, ap);
		va_end(ap);
		if (w < 0) {
			b->oom = 1;
			return;
		}
		if ((size_t)w < b->cap - b->n) {
			b->n += (size_t)w;
			return;
		}
		size_t nc = b->cap * 2 + (size_t)w;
		char *np = realloc(b->p, nc);
		if (!np) {
			b->oom = 1;
			return;
		}
		b->p = np;
		b->cap = nc;
	}
}

static double ago_s(int64_t now, int64_t t) { return (double)(now - t) * 1e-9; }

static void status(rd_daemon *d, sbuf *b)
{
	int64_t now = rt_now_ns();
	char ab[80];
	sb_printf(b, "retargetd %s, pid %d, up %.1f s, listening on %s, control %s\n", RD_VERSION,
		  (int)getpid(), ago_s(now, d->start_ns), d->listen_name, d->cfg.control);
	sb_printf(b, "budget %.2f ms, solver %s (%s kernels), distance hold %.0f ms, stream timeout %d ms, subscriber timeout %d ms, single-threaded\n",
		  d->cfg.budget_ms, d->cfg.solver_paper ? "paper" : "fast",
		  rt_solver_isa_name(rt_solver_isa_default()), d->cfg.hold_ms, d->cfg.stream_timeout_ms,
		  d->cfg.subscriber_timeout_ms);
	sb_printf(b,
		  "datagrams: %llu in (%llu batches, p50 %.0f p99 %.0f per batch), %llu out, %llu send errors\n",
		  (unsigned long long)d->datagrams_in, (unsigned long long)d->batches,
		  rd_hist_quantile(&d->batch_hist, 0.5), rd_hist_quantile(&d->batch_hist, 0.99),
		  (unsigned long long)d->datagrams_out, (unsigned long long)d->send_errors);
	sb_printf(b, "dropped before a stream:");
	for (int r = 1; r < RD_BAD_COUNT_; r++)
		sb_printf(b, " %s %llu", rd_bad_name(r), (unsigned long long)d->bad[r]);
	sb_printf(b, "\n");
	sb_printf(b,
		  "cookies %llu sent, %llu bad echoes; announce requests %llu; reloads %llu; streams retired %llu\n",
		  (unsigned long long)d->cookies_sent, (unsigned long long)d->cookies_bad,
		  (unsigned long long)d->announce_requests, (unsigned long long)d->reloads,
		  (unsigned long long)d->streams_retired);

	sb_printf(b, "\nstreams: %d (max %d)\n", d->nstreams, d->max_streams);
	for (int i = 0; i < d->max_streams; i++) {
		rd_stream *s = d->streams[i];
		if (!s)
			continue;
		int nsub = 0;
		for (int k = 0; k < d->sub_cap; k++)
			if (d->subs[k].used && rd_sub_wants(&d->subs[k], s))
				nsub++;
		const char *from = s->local ? s->attached ? "a local device" : "a local device (gone)"
					    : rd_addr_str(&s->peer, s->peerlen, ab, sizeof ab);
		sb_printf(b, "  %s: profile %s, session %016llx, from %s, last input %.1f s ago\n",
			  s->name, s->profile, (unsigned long long)s->session, from,
			  ago_s(now, s->last_rx_ns));
		if (s->rigged)
			sb_printf(b, "    skeleton %d joints -> target %d joints (%d points), target hash %08x\n",
				  s->src.njoints, s->rig.tgt.njoints, s->rig.np, s->tgt_hash);
		else
			sb_printf(b, "    skeleton %d joints, NOT RETARGETED: %s\n", s->src.njoints,
				  s->rig_error);
		sb_printf(b, "    input %s", rd_input_name(s->input));
		if (s->nanchors)
			sb_printf(b, ", %d anchors", s->nanchors);
		if (s->input == RD_INPUT_DISTANCES)
			sb_printf(b,
				  "; distance parts %llu, pairs %llu, frames solved with parts missing %llu; last solve: %d pairs measured%s",
				  (unsigned long long)s->dist_parts, (unsigned long long)s->dist_pairs,
				  (unsigned long long)s->dist_partial, s->last.pairs_measured,
				  s->last.anchored ? ", placed by the anchors" : ", body frame");
		if (s->local)
			sb_printf(b, "; local source gone %llu times", (unsigned long long)s->sources_gone);
		sb_printf(b, "\n");
		sb_printf(b,
			  "    frames in %llu, out %llu; datagrams %llu; announces %llu; new sessions %llu; lost (sequence gaps) %llu\n",
			  (unsigned long long)s->frames_in, (unsigned long long)s->frames_out,
			  (unsigned long long)s->datagrams, (unsigned long long)s->announces,
			  (unsigned long long)s->sessions, (unsigned long long)s->lost);
		sb_printf(b, "    drops:");
		for (int r = 0; r < RD_DROP_COUNT_; r++)
			sb_printf(b, " %s %llu", rd_drop_name((rd_drop)r),
				  (unsigned long long)s->drops[r]);
		sb_printf(b, "\n");
		sb_printf(b, "    deadline misses %llu (solver stopped by its deadline %llu)\n",
			  (unsigned long long)s->deadline_misses,
			  (unsigned long long)s->solver_deadline_hits);
		sb_printf(b,
			  "    retarget (solve + pose) us p50 %.0f p99 %.0f max %.0f; receive->publish us p50 %.0f p99 %.0f max %.0f\n",
			  rd_hist_quantile(&s->solve_hist, 0.5), rd_hist_quantile(&s->solve_hist, 0.99),
			  s->solve_hist.max_us, rd_hist_quantile(&s->latency_hist, 0.5),
			  rd_hist_quantile(&s->latency_hist, 0.99), s->latency_hist.max_us);
		sb_printf(b, "    subscribers %d, poses sent %llu\n", nsub,
			  (unsigned long long)s->poses_sent);
	}

	sb_printf(b,
		  "\nsubscribers: %d (max %d); %llu total, %llu refused, %llu expired, %llu unsubscribed\n",
		  d->nsubs, d->cfg.max_subscribers, (unsigned long long)d->subs_total,
		  (unsigned long long)d->subs_refused, (unsigned long long)d->subs_expired,
		  (unsigned long long)d->subs_left);
	for (int i = 0; i < d->sub_cap; i++) {
		rd_sub *u = &d->subs[i];
		if (!u->used)
			continue;
		const char *c = u->content == 1 ? "rotations" : u->content == 2 ? "positions"
										 : "rotations+positions";
		sb_printf(b, "  %s: %s of ", rd_addr_str(&u->addr, u->alen, ab, sizeof ab), c);
		if (!u->nstreams)
			sb_printf(b, "all streams");
		for (int k = 0; k < u->nstreams; k++)
			sb_printf(b, "%s%s", k ? "," : "", u->streams[k]);
		int live = 0;
		for (int k = 0; k < d->max_streams; k++)
			if (d->streams[k] && rd_sub_wants(u, d->streams[k]))
				live++;
		sb_printf(b,
			  " (%d live); since %.1f s, heartbeat %.1f s ago; poses %llu, datagrams %llu, target skeletons %llu, send errors %llu\n",
			  live, ago_s(now, u->since_ns), ago_s(now, u->last_hb_ns),
			  (unsigned long long)u->poses, (unsigned long long)u->datagrams,
			  (unsigned long long)u->targets, (unsigned long long)u->send_errors);
	}
}

/* "name value" lines, one counter each: for scripts and tests. */
static void counters(rd_daemon *d, sbuf *b)
{
	char ab[80];
#define C(name, v) sb_printf(b, "%s %llu\n", name, (unsigned long long)(v))
	C("datagrams_in", d->datagrams_in);
	C("datagrams_out", d->datagrams_out);
	C("send_errors", d->send_errors);
	for (int r = 1; r < RD_BAD_COUNT_; r++)
		sb_printf(b, "bad.%s %llu\n", rd_bad_name(r), (unsigned long long)d->bad[r]);
	C("cookies_sent", d->cookies_sent);
	C("cookies_bad", d->cookies_bad);
	C("announce_requests", d->announce_requests);
	C("reloads", d->reloads);
	C("streams", d->nstreams);
	C("streams_retired", d->streams_retired);
	C("subscribers", d->nsubs);
	C("subscribers_total", d->subs_total);
	C("subscribers_refused", d->subs_refused);
	C("subscribers_expired", d->subs_expired);
	C("subscribers_left", d->subs_left);
#undef C
	for (int i = 0; i < d->max_streams; i++) {
		rd_stream *s = d->streams[i];
		if (!s)
			continue;
#define S(key, v) sb_printf(b, "stream.%s.%s %llu\n", s->name, key, (unsigned long long)(v))
		S("rigged", s->rigged);
		S("joints", s->src.njoints);
		S("target_joints", s->rigged ? s->rig.tgt.njoints : 0);
		S("frames_in", s->frames_in);
		S("frames_out", s->frames_out);
		S("datagrams", s->datagrams);
		S("announces", s->announces);
		S("sessions", s->sessions);
		S("lost", s->lost);
		S("rebuilds", s->rebuilds);
		S("deadline_misses", s->deadline_misses);
		S("solver_deadline_hits", s->solver_deadline_hits);
		S("poses_sent", s->poses_sent);
		S("local", s->local);
		S("attached", s->local && s->attached);
		S("sources_gone", s->sources_gone);
		S("anchors", s->nanchors);
		S("dist_parts", s->dist_parts);
		S("dist_pairs", s->dist_pairs);
		S("dist_partial", s->dist_partial);
		S("pairs_measured", s->last.pairs_measured);
		S("anchored", s->last.anchored);
		S("solve_us_p50", rd_hist_quantile(&s->solve_hist, 0.5));
		S("solve_us_p99", rd_hist_quantile(&s->solve_hist, 0.99));
		S("latency_us_p50", rd_hist_quantile(&s->latency_hist, 0.5));
		S("latency_us_p99", rd_hist_quantile(&s->latency_hist, 0.99));
		for (int r = 0; r < RD_DROP_COUNT_; r++)
			sb_printf(b, "stream.%s.drop.%s %llu\n", s->name, rd_drop_name((rd_drop)r),
				  (unsigned long long)s->drops[r]);
		sb_printf(b, "stream.%s.profile %s\n", s->name, s->profile);
		sb_printf(b, "stream.%s.input %s\n", s->name, rd_input_name(s->input));
#undef S
	}
	for (int i = 0; i < d->sub_cap; i++) {
		rd_sub *u = &d->subs[i];
		if (!u->used)
			continue;
		const char *a = rd_addr_str(&u->addr, u->alen, ab, sizeof ab);
		sb_printf(b, "sub.%s.content %u\n", a, u->content);
		sb_printf(b, "sub.%s.poses %llu\n", a, (unsigned long long)u->poses);
		sb_printf(b, "sub.%s.datagrams %llu\n", a, (unsigned long long)u->datagrams);
		sb_printf(b, "sub.%s.targets %llu\n", a, (unsigned long long)u->targets);
		sb_printf(b, "sub.%s.send_errors %llu\n", a, (unsigned long long)u->send_errors);
	}
}

char *rd_status_text(rd_daemon *d, int want_counters)
{
	sbuf b = {.cap = 16384};
	b.p = malloc(b.cap);
	if (!b.p)
		return NULL;
	b.p[0] = 0;
	if (want_counters)
		counters(d, &b);
	else
		status(d, &b);
	char *dev = rd_devices_text(&d->devices, want_counters); /* sensor devices */
	if (dev)
		sb_printf(&b, "%s", dev);
	else
		b.oom = 1;
	free(dev);
	if (b.oom) {
		free(b.p);
		return NULL;
	}
	return b.p;
}

/* ------------------------------------------------------- connections */

static void ctl_close(rd_daemon *d, rd_ctl *c)
{
	if (c->fd < 0)
		return;
	rd_loop_del(&d->loop, c->fd);
	close(c->fd);
	free(c->out);
	memset(c, 0, sizeof *c);
	c->fd = -1;
}

static void on_conn(void *ctx, int fd, uint32_t events);

static rd_ctl *ctl_of(rd_daemon *d, int fd)
{
	for (int i = 0; i < RD_CTL_MAX; i++)
		if (d->ctl[i].fd == fd)
			return &d->ctl[i];
	return NULL;
}

static void answer(rd_daemon *d, rd_ctl *c)
{
	char *nl = memchr(c->in, '\n', c->nin);
	if (nl)
		*nl = 0;
	else
		c->in[c->nin < sizeof c->in ? c->nin : sizeof c->in - 1] = 0;
	char *cmd = c->in;
	while (*cmd == ' ')
		cmd++;
	size_t l = strlen(cmd);
	while (l && (cmd[l - 1] == ' ' || cmd[l - 1] == '\r'))
		cmd[--l] = 0;
	if (!strcmp(cmd, "status") || !strcmp(cmd, "counters"))
		c->out = rd_status_text(d, cmd[0] == 'c');
	else {
		c->out = malloc(128);
		if (c->out)
			snprintf(c->out, 128, "error: unknown command '%.40s' (status, counters)\n",
				 cmd);
	}
	if (!c->out) {
		ctl_close(d, c);
		return;
	}
	c->nout = strlen(c->out);
	c->off = 0;
	rd_loop_mod(&d->loop, c->fd, EPOLLOUT);
}

static void on_conn(void *ctx, int fd, uint32_t events)
{
	rd_daemon *d = ctx;
	rd_ctl *c = ctl_of(d, fd);
	if (!c)
		return;
	if (!c->out) {
		if (!(events & (EPOLLIN | EPOLLHUP | EPOLLERR)))
			return;
		ssize_t n = read(fd, c->in + c->nin, sizeof c->in - 1 - c->nin);
		if (n < 0 && (errno == EAGAIN || errno == EINTR))
			return;
		if (n > 0)
			c->nin += (size_t)n;
		if (n <= 0 || memchr(c->in, '\n', c->nin) || c->nin >= sizeof c->in - 1)
			answer(d, c);
		return;
	}
	while (c->off < c->nout) {
		ssize_t n = write(fd, c->out + c->off, c->nout - c->off);
		if (n < 0) {
			if (errno == EAGAIN || errno == EINTR)
				return;
			break;
		}
		c->off += (size_t)n;
	}
	ctl_close(d, c);
}

static void on_accept(void *ctx, int fd, uint32_t events)
{
	rd_daemon *d = ctx;
	(void)events;
	for (;;) {
		int cfd = accept4(fd, NULL, NULL, SOCK_NONBLOCK | SOCK_CLOEXEC);
		if (cfd < 0)
			return;
		rd_ctl *c = ctl_of(d, -1);
		rt_err err;
		if (!c || rd_loop_add(&d->loop, cfd, EPOLLIN, on_conn, d, &err)) {
			/* all slots busy: the client sees EOF and retries */
			close(cfd);
			continue;
		}
		c->fd = cfd;
		c->since_ns = rt_now_ns();
	}
}

int rd_control_open(rd_daemon *d, rt_err *err)
{
	for (int i = 0; i < RD_CTL_MAX; i++)
		d->ctl[i].fd = -1;
	const char *path = d->cfg.control;
	struct sockaddr_un sa;
	memset(&sa, 0, sizeof sa);
	sa.sun_family = AF_UNIX;
	if (strlen(path) >= sizeof sa.sun_path)
		return rt_err_set(err, RT_ERR_INVALID, "control socket path too long: %s", path);
	strcpy(sa.sun_path, path);

	/* the directory (systemd's RuntimeDirectory= makes /run/retargetd;
	 * by hand it may be missing) */
	char dir[sizeof sa.sun_path];
	snprintf(dir, sizeof dir, "%s", path);
	char *slash = strrchr(dir, '/');
	if (slash && slash != dir) {
		*slash = 0;
		if (mkdir(dir, 0755) && errno != EEXIST)
			return rt_err_set(err, RT_ERR_IO, "control socket directory %s: %s", dir,
					  strerror(errno));
	}

	int fd = socket(AF_UNIX, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
	if (fd < 0)
		return rt_err_set(err, RT_ERR_IO, "socket: %s", strerror(errno));
	if (bind(fd, (struct sockaddr *)&sa, sizeof sa)) {
		if (errno != EADDRINUSE)
			goto fail;
		/* a socket file left behind, or another daemon on it? */
		int probe = socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
		int alive = probe >= 0 && connect(probe, (struct sockaddr *)&sa, sizeof sa) == 0;
		if (probe >= 0)
			close(probe);
		if (alive) {
			close(fd);
			return rt_err_set(err, RT_ERR_IO,
					  "control socket %s: another retargetd is running", path);
		}
		unlink(path);
		if (bind(fd, (struct sockaddr *)&sa, sizeof sa))
			goto fail;
	}
	chmod(path, 0660);
	if (listen(fd, 16))
		goto fail;
	if (rd_loop_add(&d->loop, fd, EPOLLIN, on_accept, d, err)) {
		close(fd);
		unlink(path);
		return RT_ERR_IO;
	}
	d->ctl_fd = fd;
	return 0;
fail:;
	int e = errno;
	close(fd);
	return rt_err_set(err, RT_ERR_IO, "control socket %s: %s", path, strerror(e));
}

void rd_control_close(rd_daemon *d)
{
	for (int i = 0; i < RD_CTL_MAX; i++)
		ctl_close(d, &d->ctl[i]);
	if (d->ctl_fd >= 0) {
		rd_loop_del(&d->loop, d->ctl_fd);
		close(d->ctl_fd);
		unlink(d->cfg.control);
		d->ctl_fd = -1;
	}
}

void rd_control_tick(rd_daemon *d, int64_t now)
{
	for (int i = 0; i < RD_CTL_MAX; i++)
		if (d->ctl[i].fd >= 0 && now - d->ctl[i].since_ns > CTL_TIMEOUT_NS)
			ctl_close(d, &d->ctl[i]);
}
