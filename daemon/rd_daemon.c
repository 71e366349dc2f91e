/* retargetd: start, housekeeping, reload and stop; the systemd notify
 * protocol and watchdog; the real-time knobs.
 *
 * systemd (libsystemd's sd_notify; nothing is sent without NOTIFY_SOCKET,
 * so the daemon runs the same outside systemd):
 *   READY=1     once the UDP socket is bound (or taken from socket
 *               activation), the control socket is open and devices are
 *               enumerated and the ones present opened (rd_device.c), just before the
 *               loop runs
 *   STATUS=     streams, subscribers, drops; every RD_STATUS_MS
 *   RELOADING=1 / READY=1 around a reload (SIGHUP or retargetctl reload,
 *               which the unit's ExecReload= runs); a refused reload stays
 *               in STATUS= until one succeeds
 *   STOPPING=1  on SIGTERM / SIGINT
 *   WATCHDOG=1  when WatchdogSec= is set: a timerfd at half the interval in
 *               the one loop that also solves, so a solve that never ends
 *               (or a loop that is stuck anywhere) stops the pings and
 *               systemd restarts the daemon.
 */
#include <errno.h>
#include <sched.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <sys/mman.h>
#include <sys/timerfd.h>
#include <time.h>
#include <unistd.h>

#include <systemd/sd-daemon.h>

#include "rd_daemon.h"
#include "rt_solver.h"

#define RD_STATUS_MS 2000 /* STATUS= period */

static const char *endpoint(rd_daemon *d)
{
	for (int i = 0; i < d->ninputs; i++)
		if (d->in[i].ops->endpoint && d->in[i].ops->endpoint(d->in[i].self))
			return d->in[i].ops->endpoint(d->in[i].self);
	return "(nothing)";
}

static void notify_status(rd_daemon *d, const char *extra)
{
	if (!d->notify)
		return;
	uint64_t drops = 0;
	for (int i = 0; i < d->ninputs; i++)
		if (d->in[i].ops->dropped)
			drops += d->in[i].ops->dropped(d->in[i].self);
	for (int i = 0; i < d->max_streams; i++)
		if (d->streams && d->streams[i])
			for (int r = 0; r < RD_DROP_COUNT_; r++)
				drops += d->streams[i]->drops[r];
	const int receivers = rd_outputs_receivers(d, NULL); /* subscribers */
	sd_notifyf(0, "%sSTATUS=%d streams, %d subscribers, %llu dropped; UDP %s%s%.300s%s",
		   extra ? extra : "", d->nstreams, receivers, (unsigned long long)drops, endpoint(d),
		   d->reload_refused ? "; RELOAD REFUSED: " : "",
		   d->reload_refused ? d->reload_err.msg : "",
		   d->reload_refused ? " (running the previous configuration)" : "");
}

static void on_signal(void *ctx, int signo)
{
	rd_daemon *d = ctx;
	if (signo == SIGHUP) {
		rd_daemon_reload(d, NULL);
		return;
	}
	rd_log(RD_LOG_NOTICE, "%s: stopping", signo == SIGTERM ? "SIGTERM" : "SIGINT");
	if (d->notify)
		sd_notify(0, "STOPPING=1\nSTATUS=stopping");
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
	for (int i = 0; i < d->noutputs; i++)
		if (d->out[i].ops->tick)
			d->out[i].ops->tick(d->out[i].self, now);
	rd_control_tick(d, now);
	for (int i = 0; i < d->ninputs; i++)
		if (d->in[i].ops->tick)
			d->in[i].ops->tick(d->in[i].self, now);
	if (d->notify && now - d->status_ns >= (int64_t)RD_STATUS_MS * 1000000) {
		d->status_ns = now;
		notify_status(d, NULL);
	}
}

/* The watchdog timer runs in the loop that solves: if it fires, the loop is
 * alive. */
static void on_watchdog(void *ctx, int fd, uint32_t events)
{
	rd_daemon *d = ctx;
	(void)events;
	uint64_t n;
	if (read(fd, &n, sizeof n) < 0) {
		/* EAGAIN: spurious wakeup; a ping costs nothing */
	}
	sd_notify(0, "WATCHDOG=1");
	d->wd_pings++;
}

static int watchdog_open(rd_daemon *d, rt_err *err)
{
	uint64_t usec = 0;
	int r = sd_watchdog_enabled(0, &usec);
	if (r < 0)
		rd_log(RD_LOG_WARNING, "watchdog: %s; running without", strerror(-r));
	if (r <= 0 || usec == 0)
		return 0;
	d->wd_usec = usec;
	uint64_t half = usec / 2;
	int fd = timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC);
	if (fd < 0)
		return rt_err_set(err, RT_ERR_IO, "watchdog timerfd: %s", strerror(errno));
	struct itimerspec it;
	it.it_interval.tv_sec = (time_t)(half / 1000000);
	it.it_interval.tv_nsec = (long)(half % 1000000) * 1000;
	if (!it.it_interval.tv_sec && !it.it_interval.tv_nsec)
		it.it_interval.tv_nsec = 1000;
	it.it_value = it.it_interval;
	if (timerfd_settime(fd, 0, &it, NULL)) {
		close(fd);
		return rt_err_set(err, RT_ERR_IO, "watchdog timerfd: %s", strerror(errno));
	}
	int rc = rd_loop_add(&d->loop, fd, EPOLLIN, on_watchdog, d, err);
	if (rc) {
		close(fd);
		return rc;
	}
	d->wd_fd = fd;
	rd_log(RD_LOG_INFO, "watchdog: %.3f s, pinging every %.3f s", (double)usec / 1e6,
	       (double)half / 1e6);
	return 0;
}

static void on_idle(void *ctx) { rd_streams_solve_pending(ctx); }

/* Open every entry of the tables: publishers first (an input may hand
 * them a frame as soon as it is open), then inputs, in the tables'
 * order. */
static int open_adapters(rd_daemon *d, rt_err *err)
{
	for (int i = 0; rd_outputs[i]; i++) {
		if (d->noutputs == RD_MAX_ADAPTERS)
			return rt_err_set(err, RT_ERR_LIMIT, "more than %d publishers", RD_MAX_ADAPTERS);
		rd_output_inst *o = &d->out[d->noutputs];
		o->ops = rd_outputs[i];
		o->self = calloc(1, o->ops->size);
		if (!o->self)
			return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
		d->noutputs++; /* closed by rd_daemon_free, also when open fails */
		int rc = o->ops->open(o->self, d, &d->cfg, err);
		if (rc)
			return rc;
	}
	for (int i = 0; rd_inputs[i]; i++) {
		if (d->ninputs == RD_MAX_ADAPTERS)
			return rt_err_set(err, RT_ERR_LIMIT, "more than %d inputs", RD_MAX_ADAPTERS);
		rd_input_inst *in = &d->in[d->ninputs];
		in->ops = rd_inputs[i];
		in->self = calloc(1, in->ops->size);
		if (!in->self)
			return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
		d->ninputs++;
		int rc = in->ops->open(in->self, d, &d->cfg, err);
		if (rc)
			return rc;
	}
	return 0;
}

int rd_daemon_init(rd_daemon *d, const rd_cli *cli, rt_err *err)
{
	memset(d, 0, sizeof *d);
	d->ctl_fd = d->tick_fd = d->wd_fd = -1;
	d->notify = getenv("NOTIFY_SOCKET") != NULL;
	d->reload = rd_daemon_reload;
	for (int i = 0; i < RD_CTL_MAX; i++)
		d->ctl[i].fd = -1;
	d->cli = *cli;
	d->start_ns = rt_now_ns();
	rd_ratelimit rl = RD_RATELIMIT_INIT(20, 10000);
	d->rl_stream = rl;
	/* a configuration that cannot be read or does not hold together is
	 * bad input (exit 2), whatever the detail */
	int rc = rd_config_build(&d->cfg, &d->cli, err);
	if (rc)
		return RT_ERR_PARSE;
	rd_log_set_level((rd_level)d->cfg.log_level);
	if ((rc = rd_profiles_load(&d->profiles, &d->cfg, err)))
		return rc == RT_ERR_NOMEM ? rc : RT_ERR_PARSE;
	if ((rc = rd_streams_init(d, err)))
		return rc;
	if ((rc = rd_loop_init(&d->loop, on_signal, d, err)))
		return rc;
	d->loop.spin_ns = (int64_t)d->cfg.busy_poll_us * 1000;
	if ((rc = open_adapters(d, err)))
		return rc;
	if ((rc = rd_control_open(d, err)))
		return rc;
	int t = rd_loop_timer(&d->loop, RD_TICK_MS, on_tick, d, err);
	if (t < 0)
		return t;
	d->tick_fd = t;
	if ((rc = watchdog_open(d, err)))
		return rc;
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
	       "retargetd %s listening on %s (UDP), control %s; default profile: %s%s%s; %d stream rules; solver %s, %s kernels",
	       RD_VERSION, endpoint(d), d->cfg.control, prof, p->nscales ? " (scaled)" : "", others,
	       d->cfg.nrules, d->cfg.solver_paper ? "paper" : "fast",
	       rt_solver_isa_name(rt_solver_isa_default()));
	if (d->notify) {
		d->status_ns = rt_now_ns();
		notify_status(d, "READY=1\n");
	}
	int rc = rd_loop_run(&d->loop, on_idle, d);
	if (rc)
		rd_log(RD_LOG_ERR, "event loop failed");
	return rc;
}

void rd_daemon_free(rd_daemon *d)
{
	/* inputs first (the devices feed streams from their threads' rings),
	 * in the reverse order of opening */
	for (int i = d->ninputs - 1; i >= 0; i--) {
		d->in[i].ops->close(d->in[i].self);
		free(d->in[i].self);
	}
	d->ninputs = 0;
	rd_control_close(d);
	for (int i = d->noutputs - 1; i >= 0; i--) {
		d->out[i].ops->close(d->out[i].self);
		free(d->out[i].self);
	}
	d->noutputs = 0;
	rd_host_release(d); /* the UDP socket */
	if (d->tick_fd >= 0)
		close(d->tick_fd);
	if (d->wd_fd >= 0)
		close(d->wd_fd);
	d->tick_fd = d->wd_fd = -1;
	rd_loop_free(&d->loop);
	if (d->streams)
		rd_streams_free(d);
	rd_profiles_free(&d->profiles);
}

static int reload(rd_daemon *d, rt_err *err);

int rd_daemon_reload(rd_daemon *d, rt_err *err)
{
	rt_err e;
	if (!err)
		err = &e;
	if (d->notify) {
		struct timespec ts;
		clock_gettime(CLOCK_MONOTONIC, &ts);
		sd_notifyf(0, "RELOADING=1\nMONOTONIC_USEC=%llu\nSTATUS=reloading",
			   (unsigned long long)ts.tv_sec * 1000000ull +
				   (unsigned long long)ts.tv_nsec / 1000ull);
	}
	int rc = reload(d, err);
	d->reload_refused = rc != 0;
	if (rc) {
		rd_log(RD_LOG_ERR, "reload: %s; configuration unchanged", err->msg);
		d->reload_err = *err;
	}
	if (d->notify)
		notify_status(d, "READY=1\n");
	return rc;
}

static int reload(rd_daemon *d, rt_err *err)
{
	rd_config *nc = malloc(sizeof *nc);
	if (!nc)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	rd_profiles np;
	if (rd_config_build(nc, &d->cli, err) || rd_profiles_load(&np, nc, err)) {
		free(nc);
		return RT_ERR_PARSE;
	}
	for (int i = 0; i < d->ninputs; i++)
		if (d->in[i].ops->prepare && d->in[i].ops->prepare(d->in[i].self, nc, err)) {
			rd_profiles_free(&np);
			free(nc);
			return RT_ERR_PARSE;
		}
	if (strcmp(nc->listen, d->cfg.listen) || strcmp(nc->control, d->cfg.control))
		rd_log(RD_LOG_WARNING,
		       "reload: listen and control take effect at the next start (still %s, %s)",
		       d->cfg.listen, d->cfg.control);
	if (nc->max_streams != d->cfg.max_streams)
		rd_log(RD_LOG_WARNING, "reload: max_streams takes effect at the next start (still %d)",
		       d->max_streams);
	snprintf(nc->listen, sizeof nc->listen, "%s", d->cfg.listen);
	snprintf(nc->control, sizeof nc->control, "%s", d->cfg.control);
	nc->max_streams = d->cfg.max_streams;
	if (strcmp(nc->cpu_affinity, d->cfg.cpu_affinity) || nc->sched_fifo != d->cfg.sched_fifo ||
	    nc->mlockall != d->cfg.mlockall)
		rd_log(RD_LOG_WARNING, "reload: cpu_affinity, sched_fifo and mlockall take effect at "
				       "the next start");
	snprintf(nc->cpu_affinity, sizeof nc->cpu_affinity, "%s", d->cfg.cpu_affinity);
	nc->sched_fifo = d->cfg.sched_fifo;
	nc->mlockall = d->cfg.mlockall;
	d->cfg = *nc;
	free(nc);
	rd_profiles_free(&d->profiles);
	d->profiles = np;
	rd_log_set_level((rd_level)d->cfg.log_level);
	d->loop.spin_ns = (int64_t)d->cfg.busy_poll_us * 1000;
	for (int i = 0; i < d->noutputs; i++)
		if (d->out[i].ops->reload)
			d->out[i].ops->reload(d->out[i].self, &d->cfg);
	d->reloads++;
	rd_log(RD_LOG_NOTICE, "reload: configuration reloaded (%d profiles)", d->profiles.n);
	rd_streams_reprofile(d);
	for (int i = 0; i < d->ninputs; i++)
		if (d->in[i].ops->reload)
			d->in[i].ops->reload(d->in[i].self, &d->cfg);
	return 0;
}

/* ------------------------------------------------------ real-time knobs */

/* The CPUs of want that this process may not run on (they do not exist,
 * are offline, or are outside the affinity it was started with), listed
 * in out as "2,5"; and the ones it may use, as "0-1". Returns how many of
 * want are missing. */
static int cpus_missing(const cpu_set_t *want, char *out, size_t n, char *have, size_t hn)
{
	cpu_set_t ok;
	if (sched_getaffinity(0, sizeof ok, &ok))
		CPU_ZERO(&ok);
	int missing = 0;
	size_t o = 0, h = 0;
	out[0] = have[0] = 0;
	for (int c = 0; c < CPU_SETSIZE; c++) {
		if (CPU_ISSET(c, want) && !CPU_ISSET(c, &ok)) {
			int w = snprintf(out + o, n - o, "%s%d", missing ? "," : "", c);
			if (w > 0 && (size_t)w < n - o)
				o += (size_t)w;
			missing++;
		}
		if (CPU_ISSET(c, &ok) && (c == 0 || !CPU_ISSET(c - 1, &ok))) {
			int e = c;
			while (e + 1 < CPU_SETSIZE && CPU_ISSET(e + 1, &ok))
				e++;
			int w = e > c ? snprintf(have + h, hn - h, "%s%d-%d", h ? "," : "", c, e)
				      : snprintf(have + h, hn - h, "%s%d", h ? "," : "", c);
			if (w > 0 && (size_t)w < hn - h)
				h += (size_t)w;
		}
	}
	return missing;
}

int rd_daemon_realtime(rd_daemon *d)
{
	struct {
		const char *cpus;
		int fifo, mlock;
	} rt0 = {d->cfg.cpu_affinity[0] ? d->cfg.cpu_affinity : NULL, d->cfg.sched_fifo,
		 d->cfg.mlockall},
	  *rt = &rt0;
	int failed = 0;
	if (rt->cpus) {
		cpu_set_t set;
		char miss[128], have[128];
		int nmiss = 0;
		errno = 0;
		if (rd_parse_cpus(rt->cpus, &set)) {
			rd_log(RD_LOG_WARNING, "cpu affinity %s: not a CPU list; running on any CPU",
			       rt->cpus);
			failed++;
		} else if ((nmiss = cpus_missing(&set, miss, sizeof miss, have, sizeof have)) ==
			   CPU_COUNT(&set)) {
			rd_log(RD_LOG_WARNING,
			       "cpu affinity %s: no such CPU here (CPUs this daemon may use: %s; "
			       "see /sys/devices/system/cpu/online); running on any CPU",
			       rt->cpus, have[0] ? have : "unknown");
			failed++;
		} else if (sched_setaffinity(0, sizeof set, &set)) {
			rd_log(RD_LOG_WARNING, "cpu affinity %s: could not pin the daemon: %s; running "
					       "on any CPU",
			       rt->cpus, strerror(errno));
			failed++;
		} else if (nmiss) {
			rd_log(RD_LOG_WARNING,
			       "cpu affinity %s: CPU %s not here (CPUs this daemon may use: %s); "
			       "pinned to the others",
			       rt->cpus, miss, have);
			failed++;
		} else {
			rd_log(RD_LOG_INFO, "pinned to CPUs %s", rt->cpus);
		}
	}
	if (rt->fifo > 0) {
		struct sched_param sp = {.sched_priority = rt->fifo};
		if (sched_setscheduler(0, SCHED_FIFO, &sp)) {
			rd_log(RD_LOG_WARNING,
			       "SCHED_FIFO %d: could not get it: %s (needs CAP_SYS_NICE or "
			       "LimitRTPRIO=, and RestrictRealtime=no under systemd); running SCHED_OTHER",
			       rt->fifo, strerror(errno));
			failed++;
		} else {
			rd_log(RD_LOG_INFO, "SCHED_FIFO priority %d", rt->fifo);
		}
	}
	if (rt->mlock) {
		if (mlockall(MCL_CURRENT | MCL_FUTURE)) {
			rd_log(RD_LOG_WARNING,
			       "mlockall: could not lock memory: %s (needs CAP_IPC_LOCK or a large "
			       "enough LimitMEMLOCK=); running unlocked",
			       strerror(errno));
			failed++;
		} else {
			rd_log(RD_LOG_INFO, "memory locked (mlockall)");
		}
	}
	return failed;
}
