/* retargetd: start, housekeeping, reload and stop. */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <unistd.h>

#include "rd_daemon.h"

static void on_signal(void *ctx, int signo)
{
	rd_daemon *d = ctx;
	if (signo == SIGHUP) {
		rd_daemon_reload(d);
		return;
	}
	rd_log(RD_LOG_NOTICE, "%s: stopping", signo == SIGTERM ? "SIGTERM" : "SIGINT");
	d->stopping = 1;
	rd_loop_stop(&d->loop);
}

static void on_tick(void *ctx, int fd, uint32_t events)
{
	rd_daemon *d = ctx;
	(void)events;
	uint64_t n;
	if (read(fd, &n, sizeof n) < 0) {
		/* EAGAIN: nothing expired; run anyway, it is cheap */
	}
	int64_t now = rt_now_ns();
	rd_streams_tick(d, now);
	rd_subs_tick(d, now);
	rd_control_tick(d, now);
	rd_cookie_tick(&d->jar, now / 1000000000);
}

static void on_idle(void *ctx) { rd_streams_solve_pending(ctx); }

static void ratelimits(rd_daemon *d)
{
	rd_ratelimit a = RD_RATELIMIT_INIT(10, 10000), b = RD_RATELIMIT_INIT(20, 10000),
		      c = RD_RATELIMIT_INIT(10, 10000);
	d->rl_bad = a;
	d->rl_stream = b;
	d->rl_sub = c;
}

int rd_daemon_init(rd_daemon *d, const rd_cli *cli, rt_err *err)
{
	memset(d, 0, sizeof *d);
	d->udp_fd = d->ctl_fd = d->tick_fd = -1;
	for (int i = 0; i < RD_CTL_MAX; i++)
		d->ctl[i].fd = -1;
	d->cli = *cli;
	d->start_ns = rt_now_ns();
	ratelimits(d);
	/* a configuration that cannot be read or does not hold together is
	 * bad input (exit 2), whatever the detail */
	int rc = rd_config_build(&d->cfg, &d->cli, err);
	if (rc)
		return RT_ERR_PARSE;
	rd_log_set_level((rd_level)d->cfg.log_level);
	if ((rc = rd_profiles_load(&d->profiles, &d->cfg, err)))
		return rc == RT_ERR_NOMEM ? rc : RT_ERR_PARSE;
	if ((rc = rd_cookie_init(&d->jar, d->start_ns / 1000000000, err)))
		return rc;
	d->sources = calloc(RD_SOURCES, sizeof *d->sources);
	if (!d->sources)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	if ((rc = rd_streams_init(d, err)) || (rc = rd_subs_init(d, err)))
		return rc;
	if ((rc = rd_loop_init(&d->loop, on_signal, d, err)))
		return rc;
	d->loop.spin_ns = (int64_t)d->cfg.busy_poll_us * 1000;
	if ((rc = rd_net_open(d, err)))
		return rc;
	if ((rc = rd_loop_add(&d->loop, d->udp_fd, EPOLLIN, rd_net_on_udp, d, err)))
		return rc;
	if ((rc = rd_control_open(d, err)))
		return rc;
	int t = rd_loop_timer(&d->loop, RD_TICK_MS, on_tick, d, err);
	if (t < 0)
		return t;
	d->tick_fd = t;
	return 0;
}

int rd_daemon_run(rd_daemon *d)
{
	char prof[2 * RD_PATH_LEN + 16];
	const rd_profile_def *p = &d->cfg.profiles[0];
	if (p->target[0])
		snprintf(prof, sizeof prof, "%s%s%s", p->target, p->map[0] ? ", map " : "", p->map);
	else
		snprintf(prof, sizeof prof, "the sender's own skeleton");
	char others[512] = "";
	for (int i = 1, off = 0; i < d->cfg.nprofiles; i++) {
		int w = snprintf(others + off, sizeof others - (size_t)off, "%s%s", i > 1 ? ", " : "; profiles ",
				 d->cfg.profiles[i].name);
		if (w < 0 || (size_t)w >= sizeof others - (size_t)off)
			break;
		off += w;
	}
	rd_log(RD_LOG_NOTICE,
	       "retargetd %s listening on %s (UDP), control %s; default profile: %s%s%s; %d stream rules",
	       RD_VERSION, d->listen_name, d->cfg.control, prof, p->nscales ? " (scaled)" : "", others,
	       d->cfg.nrules);
	int rc = rd_loop_run(&d->loop, on_idle, d);
	if (rc)
		rd_log(RD_LOG_ERR, "event loop failed");
	return rc;
}

void rd_daemon_free(rd_daemon *d)
{
	rd_control_close(d);
	if (d->udp_fd >= 0)
		close(d->udp_fd);
	if (d->tick_fd >= 0)
		close(d->tick_fd);
	d->udp_fd = d->tick_fd = -1;
	rd_loop_free(&d->loop);
	if (d->streams)
		rd_streams_free(d);
	if (d->subs)
		rd_subs_free(d);
	free(d->sources);
	d->sources = NULL;
	rd_profiles_free(&d->profiles);
}

void rd_daemon_reload(rd_daemon *d)
{
	rt_err err;
	rd_config *nc = malloc(sizeof *nc);
	if (!nc) {
		rd_log(RD_LOG_ERR, "SIGHUP: out of memory, configuration unchanged");
		return;
	}
	rd_profiles np;
	if (rd_config_build(nc, &d->cli, &err) || rd_profiles_load(&np, nc, &err)) {
		rd_log(RD_LOG_ERR, "SIGHUP: %s; configuration unchanged", err.msg);
		free(nc);
		return;
	}
	if (strcmp(nc->listen, d->cfg.listen) || strcmp(nc->control, d->cfg.control))
		rd_log(RD_LOG_WARNING,
		       "SIGHUP: listen and control take effect at the next start (still %s, %s)",
		       d->cfg.listen, d->cfg.control);
	if (nc->max_streams != d->cfg.max_streams)
		rd_log(RD_LOG_WARNING, "SIGHUP: max_streams takes effect at the next start (still %d)",
		       d->max_streams);
	snprintf(nc->listen, sizeof nc->listen, "%s", d->cfg.listen);
	snprintf(nc->control, sizeof nc->control, "%s", d->cfg.control);
	nc->max_streams = d->cfg.max_streams;
	d->cfg = *nc;
	free(nc);
	rd_profiles_free(&d->profiles);
	d->profiles = np;
	rd_log_set_level((rd_level)d->cfg.log_level);
	d->loop.spin_ns = (int64_t)d->cfg.busy_poll_us * 1000;
	rd_subs_resize(d);
	d->reloads++;
	rd_log(RD_LOG_NOTICE, "SIGHUP: configuration reloaded (%d profiles)", d->profiles.n);
	rd_streams_reprofile(d);
}
