/* retargetd: the real-time retargeting daemon.
 *
 *   retargetd [--config FILE] [--listen HOST:PORT] [--control PATH]
 *             [--target TGT.bvh [--map MAP]] [--scale NAME=F]...
 *             [--budget-ms X] [--hold-ms X] [--max-subscribers N] [--log-level L]
 *             [--busy-poll-us N] [--cpu-affinity LIST] [--sched-fifo PRIO]
 *             [--mlockall] [--solver fast|paper] [--paper]
 *
 * Exit status: 0 after SIGTERM / SIGINT, 2 bad configuration or options,
 * 1 other failure (a socket that cannot be bound, ...).
 */
#include <getopt.h>
#include <sched.h>
#include <limits.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rd_daemon.h"
#include "rd_settings.h"

#define EXIT_BADINPUT 2

static const char usage_head[] =
	"Usage: retargetd [options]\n"
	"\n"
	"Receive live streams of joint positions (or of measured distances) over UDP,\n"
	"retarget every frame onto its profile's target skeleton within a time budget,\n"
	"and publish the poses to subscribers (see proto/PROTOCOL.md). Runs on embedded\n"
	"defaults without a config file: UDP 127.0.0.1:7650, every stream onto the\n"
	"sender's own skeleton.\n"
	"\n";
static const char usage_tail[] =
	"systemd: Type=notify (READY=1, STATUS=, RELOADING=1, STOPPING=1), the\n"
	"watchdog (WatchdogSec=) and socket activation (a UDP socket handed by\n"
	"retargetd.socket replaces --listen) when run by systemd.\n"
	"\n"
	"Signals: SIGTERM / SIGINT stop; SIGHUP re-reads the config (streams whose\n"
	"profile did not change keep running untouched).\n"
	"Environment: RETARGETD_ISA=scalar|avx2|avx512 caps the solver's kernels\n"
	"(default: the best this CPU has; the portable one solves to the same result).\n"
	"Exit status: 0 stopped by a signal, 2 bad options or configuration, 1 failure.\n";

static int bad(const char *fmt, const char *a)
{
	fprintf(stderr, "retargetd: ");
	fprintf(stderr, fmt, a);
	fprintf(stderr, "\nTry 'retargetd --help'.\n");
	return EXIT_BADINPUT;
}

/* The options are the rows of rd_settings.c with a flag: getopt_long's
 * table and the short-option string are built from them. */
static int parse_args(int argc, char **argv, rd_cli *c)
{
	static struct option lo[RD_S_COUNT_ + 1];
	static char shorts[2 * RD_S_COUNT_ + 2];
	int nlo = 0, ns = 0;
	shorts[ns++] = ':';
	for (int i = 0; i < RD_S_COUNT_; i++) {
		const rd_setting *s = &rd_settings[i];
		if (!s->flag)
			continue;
		const int arg = s->metavar != NULL;
		lo[nlo++] = (struct option){s->flag, arg ? required_argument : no_argument, 0, 256 + i};
		if (s->shortopt) {
			shorts[ns++] = s->shortopt;
			if (arg)
				shorts[ns++] = ':';
		}
	}
	lo[nlo] = (struct option){0, 0, 0, 0};
	shorts[ns] = 0;
	rd_cli_init(c);
	/* a scratch configuration: each value is checked as it is read */
	static rd_config scratch;
	char msg[RT_ERR_LEN];
	int o;
	opterr = 0;
	while ((o = getopt_long(argc, argv, shorts, lo, NULL)) != -1) {
		if (o == ':')
			return bad("option '%s' needs an argument", argv[optind - 1]);
		int id = -1;
		if (o >= 256)
			id = o - 256;
		else
			for (int i = 0; i < RD_S_COUNT_ && id < 0; i++)
				if (rd_settings[i].flag && rd_settings[i].shortopt == o)
					id = i;
		if (id < 0)
			return bad("unknown option '%s'", argv[optind - 1]);
		const rd_setting *s = &rd_settings[id];
		switch (id) {
		case RD_S_CONFIG: c->config = optarg; break;
		case RD_S_TARGET: c->target = optarg; break;
		case RD_S_MAP: c->map = optarg; break;
		case RD_S_SCALE:
			if (c->nscales >= RD_MAX_SCALES)
				return bad("too many --scale options (at most 32)%s", "");
			c->scales[c->nscales++] = optarg;
			break;
		case RD_S_PAPER: c->set[RD_S_SOLVER] = "paper"; break;
		case RD_S_HELP:
			fputs(usage_head, stdout);
			rd_settings_help(stdout);
			fputs("\n", stdout);
			fputs(usage_tail, stdout);
			exit(0);
		case RD_S_VERSION: printf("retargetd %s\n", RD_VERSION); exit(0);
		default: {
			const char *v = s->metavar ? optarg : "yes";
			if (rd_setting_apply(&scratch, id, v, msg, sizeof msg)) {
				fprintf(stderr, "retargetd: --%s: %s\nTry 'retargetd --help'.\n", s->flag,
					msg);
				return EXIT_BADINPUT;
			}
			c->set[id] = v;
		}
		}
	}
	if (optind < argc)
		return bad("unexpected argument '%s'", argv[optind]);
	if (c->map && !c->target)
		return bad("%s--map needs --target", "");
	return 0;
}

int main(int argc, char **argv)
{
	rd_cli cli;
	int rc = parse_args(argc, argv, &cli);
	if (rc)
		return rc;
	const int level = cli.set[RD_S_LOG_LEVEL] ? rd_log_parse_level(cli.set[RD_S_LOG_LEVEL]) : -1;
	rd_log_init(level >= 0 ? (rd_level)level : RD_LOG_INFO);

	/* ~0.5 MB of batch buffers and arena: not on the stack */
	static rd_daemon d;
	rt_err err;
	rc = rd_daemon_init(&d, &cli, &err);
	if (rc) {
		rd_log(RD_LOG_ERR, "%s", err.msg);
		rd_daemon_free(&d);
		return rc == RT_ERR_PARSE || rc == RT_ERR_MISMATCH || rc == RT_ERR_INVALID
			       ? EXIT_BADINPUT
			       : 1;
	}
	rd_daemon_realtime(&d);
	rc = rd_daemon_run(&d);
	rd_daemon_free(&d);
	rd_log(RD_LOG_INFO, "stopped");
	return rc ? 1 : 0;
}
