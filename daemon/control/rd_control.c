/* retargetd: the control socket (a UNIX stream socket, for retargetctl).
 *
 * One request per connection: the client writes a command line ("status",
 * "counters" or "reload"), the daemon writes the answer and closes.
 * "reload" re-reads the configuration as SIGHUP does and answers with the
 * verdict: "ok: ..." or "error: WHY; configuration unchanged" (the unit's
 * ExecReload= runs `retargetctl reload`, so `systemctl reload` fails when
 * the new configuration is refused). Everything is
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

#include "rd_control.h"

#include "rd_input.h"
#include "rd_output.h"
#include "rd_stream.h"
#include "rt_solver.h"

#define CTL_TIMEOUT_NS (2 * 1000000000LL)

/* ------------------------------------------------------------ report */

static double ago_s(int64_t now, int64_t t) { return (double)(now - t) * 1e-9; }

/* Every input's and every publisher's part `part` of the report. */
static void parts(rd_daemon *d, FILE *f, int inputs, int part, int counters)
{
	if (inputs) {
		for (int i = 0; i < d->ninputs; i++)
			if (d->in[i].ops->report)
				d->in[i].ops->report(d->in[i].self, f, part, counters);
	} else {
		for (int i = 0; i < d->noutputs; i++)
			if (d->out[i].ops->report)
				d->out[i].ops->report(d->out[i].self, f, part, counters);
	}
}

static const char *endpoint(rd_daemon *d)
{
	for (int i = 0; i < d->ninputs; i++)
		if (d->in[i].ops->endpoint && d->in[i].ops->endpoint(d->in[i].self))
			return d->in[i].ops->endpoint(d->in[i].self);
	return "(nothing)";
}

static void status(rd_daemon *d, FILE *b)
{
	int64_t now = rt_now_ns();
	char ab[80];
	fprintf(b, "retargetd %s, pid %d, up %.1f s, listening on %s, control %s\n", RD_VERSION,
		(int)getpid(), ago_s(now, d->start_ns), endpoint(d), d->cfg.control);
	fprintf(b, "budget %.2f ms, solver %s (%s kernels), distance hold %.0f ms, stream timeout %d ms, subscriber timeout %d ms, single-threaded\n",
		d->cfg.budget_ms, d->cfg.solver_paper ? "paper" : "fast",
		rt_solver_isa_name(rt_solver_isa_default()), d->cfg.hold_ms, d->cfg.stream_timeout_ms,
		d->cfg.subscriber_timeout_ms);
	parts(d, b, 1, RD_REPORT_HEAD, 0);
	fprintf(b, "reloads %llu; streams retired %llu\n", (unsigned long long)d->reloads,
		(unsigned long long)d->streams_retired);
	parts(d, b, 0, RD_REPORT_HEAD, 0);

	fprintf(b, "\nstreams: %d (max %d)\n", d->nstreams, d->max_streams);
	for (int i = 0; i < d->max_streams; i++) {
		rd_stream *s = d->streams[i];
		if (!s)
			continue;
		int nsub = rd_outputs_receivers(d, s);
		const char *from = s->local	  ? s->attached ? "a local device" : "a local device (gone)"
				   : s->origin ? s->origin(s->origin_ctx, s, ab, sizeof ab)
					       : "(unknown)";
		fprintf(b, "  %s: profile %s, session %016llx, from %s, last input %.1f s ago\n",
			s->name, s->profile, (unsigned long long)s->session, from,
			ago_s(now, s->last_rx_ns));
		if (s->rigged)
			fprintf(b, "    skeleton %d joints -> target %d joints (%d points), target hash %08x\n",
				s->src.njoints, s->rig.tgt.njoints, s->rig.np, s->tgt_hash);
		else
			fprintf(b, "    skeleton %d joints, NOT RETARGETED: %s\n", s->src.njoints,
				s->rig_error);
		fprintf(b, "    input %s", rd_input_name(s->input));
		if (s->nanchors)
			fprintf(b, ", %d anchors", s->nanchors);
		if (s->input == RD_INPUT_DISTANCES)
			fprintf(b,
				"; distance parts %llu, pairs %llu, frames solved with parts missing %llu; last solve: %d pairs measured%s",
				(unsigned long long)s->dist_parts, (unsigned long long)s->dist_pairs,
				(unsigned long long)s->dist_partial, s->last.pairs_measured,
				s->last.anchored ? ", placed by the anchors" : ", body frame");
		if (s->local)
			fprintf(b, "; local source gone %llu times", (unsigned long long)s->sources_gone);
		fprintf(b, "\n");
		fprintf(b,
			"    frames in %llu, out %llu; datagrams %llu; announces %llu; new sessions %llu; lost (sequence gaps) %llu\n",
			(unsigned long long)s->frames_in, (unsigned long long)s->frames_out,
			(unsigned long long)s->datagrams, (unsigned long long)s->announces,
			(unsigned long long)s->sessions, (unsigned long long)s->lost);
		fprintf(b, "    drops:");
		for (int r = 0; r < RD_DROP_COUNT_; r++)
			fprintf(b, " %s %llu", rd_drop_name((rd_drop)r), (unsigned long long)s->drops[r]);
		fprintf(b, "\n");
		fprintf(b, "    deadline misses %llu (solver stopped by its deadline %llu)\n",
			(unsigned long long)s->deadline_misses,
			(unsigned long long)s->solver_deadline_hits);
		fprintf(b,
			"    retarget (solve + pose) us p50 %.0f p99 %.0f max %.0f; receive->publish us p50 %.0f p99 %.0f max %.0f\n",
			rd_hist_quantile(&s->solve_hist, 0.5), rd_hist_quantile(&s->solve_hist, 0.99),
			s->solve_hist.max_us, rd_hist_quantile(&s->latency_hist, 0.5),
			rd_hist_quantile(&s->latency_hist, 0.99), s->latency_hist.max_us);
		fprintf(b, "    subscribers %d, poses sent %llu\n", nsub,
			(unsigned long long)s->poses_sent);
	}
	parts(d, b, 0, RD_REPORT_TAIL, 0);
	parts(d, b, 1, RD_REPORT_TAIL, 0);
}

/* "name value" lines, one counter each: for scripts and tests. */
static void counters(rd_daemon *d, FILE *b)
{
	parts(d, b, 1, RD_REPORT_HEAD, 1);
#define C(name, v) fprintf(b, "%s %llu\n", name, (unsigned long long)(v))
	C("reloads", d->reloads);
	C("streams", d->nstreams);
	C("streams_retired", d->streams_retired);
#undef C
	parts(d, b, 0, RD_REPORT_HEAD, 1);
	for (int i = 0; i < d->max_streams; i++) {
		rd_stream *s = d->streams[i];
		if (!s)
			continue;
#define S(key, v) fprintf(b, "stream.%s.%s %llu\n", s->name, key, (unsigned long long)(v))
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
			fprintf(b, "stream.%s.drop.%s %llu\n", s->name, rd_drop_name((rd_drop)r),
				(unsigned long long)s->drops[r]);
		fprintf(b, "stream.%s.profile %s\n", s->name, s->profile);
		fprintf(b, "stream.%s.input %s\n", s->name, rd_input_name(s->input));
#undef S
	}
	/* each publisher's share of a frame (0.1 us resolution) */
	for (int i = 0; i < d->noutputs; i++) {
		const rd_output_inst *o = &d->out[i];
		fprintf(b, "output.%s.publishes %llu\n", o->ops->name,
			(unsigned long long)o->publishes);
		fprintf(b, "output.%s.publish_us_p50 %.1f\n", o->ops->name,
			0.1 * rd_hist_quantile(&o->publish_hist, 0.5));
		fprintf(b, "output.%s.publish_us_p99 %.1f\n", o->ops->name,
			0.1 * rd_hist_quantile(&o->publish_hist, 0.99));
	}
	parts(d, b, 0, RD_REPORT_TAIL, 1);
	parts(d, b, 1, RD_REPORT_TAIL, 1);
}

char *rd_status_text(rd_daemon *d, int want_counters)
{
	char *p = NULL;
	size_t n = 0;
	FILE *f = open_memstream(&p, &n);
	if (!f)
		return NULL;
	if (want_counters)
		counters(d, f);
	else
		status(d, f);
	if (fclose(f)) {
		free(p);
		return NULL;
	}
	return p;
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

/* "reload": the verdict, one line */
static char *reload_answer(rd_daemon *d)
{
	rt_err err;
	char *out = malloc(RT_ERR_LEN + 64);
	if (!out)
		return NULL;
	if (d->reload(d, &err))
		snprintf(out, RT_ERR_LEN + 64, "error: %s; configuration unchanged\n", err.msg);
	else
		snprintf(out, RT_ERR_LEN + 64, "ok: configuration reloaded (%d profiles)\n",
			 d->profiles.n);
	return out;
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
	else if (!strcmp(cmd, "reload"))
		c->out = reload_answer(d);
	else {
		c->out = malloc(128);
		if (c->out)
			snprintf(c->out, 128,
				 "error: unknown command '%.40s' (status, counters, reload)\n", cmd);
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
