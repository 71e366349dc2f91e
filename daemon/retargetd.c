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

#define EXIT_BADINPUT 2

static const char usage_text[] =
	"Usage: retargetd [options]\n"
	"\n"
	"Receive live streams of joint positions (or of measured distances) over UDP,\n"
	"retarget every frame onto its profile's target skeleton within a time budget,\n"
	"and publish the poses to subscribers (see proto/PROTOCOL.md). Runs on embedded\n"
	"defaults without a config file: UDP 127.0.0.1:7650, every stream onto the\n"
	"sender's own skeleton.\n"
	"\n"
	"  -c, --config FILE      INI configuration (default " RD_DEFAULT_CONFIG ";\n"
	"                         a missing default file means the embedded defaults)\n"
	"  -l, --listen HOST:PORT UDP address for senders and subscribers\n"
	"                         (default " RD_DEFAULT_LISTEN "; [V6ADDR]:PORT for IPv6)\n"
	"      --control PATH     control socket for retargetctl\n"
	"                         (default " RD_DEFAULT_CONTROL ")\n"
	"Default profile (as the retarget tool; together they replace the config's\n"
	"[profile default]):\n"
	"  -t, --target TGT.bvh   retarget onto TGT.bvh's HIERARCHY, joints by name\n"
	"  -m, --map MAP          joint-name map, one 'SOURCE TARGET' per line\n"
	"  -s, --scale NAME=F     multiply the bones leaving joint NAME (a glob) by F;\n"
	"                         repeatable, applied in order\n"
	"Limits:\n"
	"      --budget-ms X      receive-to-publish budget per frame (default 5)\n"
	"      --hold-ms X        distance streams: a measured pair missing from a\n"
	"                         frame keeps its last value this long (default 100)\n"
	"      --max-subscribers N  (default 64)\n"
	"Solver:\n"
	"      --solver fast|paper  fast (default): L-BFGS preconditioned by the\n"
	"                         pairs' Gauss-Newton matrix, temporal term, contact\n"
	"                         weights (README \"Speed\"); paper: the paper's\n"
	"                         exact method, plain spectral gradient with the\n"
	"                         Zhang-Hager line search, eq. 6 weights only\n"
	"      --paper            the same as --solver paper\n"
	"      --log-level L      error, warning, notice, info (default), debug\n"
	"      --busy-poll-us N   after each event, poll for N microseconds before\n"
	"                         sleeping: a CPU for lower latency (default 0)\n"
	"Real-time (all off by default, also [daemon] cpu_affinity, sched_fifo and\n"
	"mlockall; what cannot be had is logged, and the daemon runs on without it):\n"
	"      --cpu-affinity LIST  pin the daemon to these CPUs (e.g. 1 or 0,2-3; the\n"
	"                         ones this machine has: /sys/devices/system/cpu/online)\n"
	"      --sched-fifo PRIO  run SCHED_FIFO at priority PRIO (1..99); needs\n"
	"                         CAP_SYS_NICE or an RLIMIT_RTPRIO of at least PRIO\n"
	"      --mlockall         lock all memory (mlockall); needs CAP_IPC_LOCK or\n"
	"                         a large enough RLIMIT_MEMLOCK\n"
	"systemd: Type=notify (READY=1, STATUS=, RELOADING=1, STOPPING=1), the\n"
	"watchdog (WatchdogSec=) and socket activation (a UDP socket handed by\n"
	"retargetd.socket replaces --listen) when run by systemd.\n"
	"  -h, --help             this help\n"
	"  -V, --version          print the version\n"
	"\n"
	"Signals: SIGTERM / SIGINT stop; SIGHUP re-reads the config (streams whose\n"
	"profile did not change keep running untouched; a config that does not hold\n"
	"together is refused and the old one kept). retargetctl reload does the same\n"
	"and returns the verdict.\n"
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

static int parse_args(int argc, char **argv, rd_cli *c)
{
	enum { O_CONTROL = 256, O_BUDGET, O_MAXSUB, O_LOGLEVEL, O_BUSY, O_CPUS, O_FIFO, O_MLOCK,
	       O_HOLD, O_SOLVER, O_PAPER };
	static const struct option lo[] = {
		{"config", required_argument, 0, 'c'},
		{"listen", required_argument, 0, 'l'},
		{"control", required_argument, 0, O_CONTROL},
		{"target", required_argument, 0, 't'},
		{"map", required_argument, 0, 'm'},
		{"scale", required_argument, 0, 's'},
		{"budget-ms", required_argument, 0, O_BUDGET},
		{"hold-ms", required_argument, 0, O_HOLD},
		{"solver", required_argument, 0, O_SOLVER},
		{"paper", no_argument, 0, O_PAPER},
		{"max-subscribers", required_argument, 0, O_MAXSUB},
		{"log-level", required_argument, 0, O_LOGLEVEL},
		{"busy-poll-us", required_argument, 0, O_BUSY},
		{"cpu-affinity", required_argument, 0, O_CPUS},
		{"sched-fifo", required_argument, 0, O_FIFO},
		{"mlockall", no_argument, 0, O_MLOCK},
		{"help", no_argument, 0, 'h'},
		{"version", no_argument, 0, 'V'},
		{0, 0, 0, 0},
	};
	rd_cli_init(c);
	int o;
	opterr = 0;
	while ((o = getopt_long(argc, argv, ":c:l:t:m:s:hV", lo, NULL)) != -1) {
		switch (o) {
		case 'c': c->config = optarg; break;
		case 'l': c->listen = optarg; break;
		case O_CONTROL: c->control = optarg; break;
		case 't': c->target = optarg; break;
		case 'm': c->map = optarg; break;
		case 's':
			if (c->nscales >= RD_MAX_SCALES)
				return bad("too many --scale options (at most 32)%s", "");
			c->scales[c->nscales++] = optarg;
			break;
		case O_BUDGET:
			if (rd_parse_double(optarg, 0.05, 1000, &c->budget_ms))
				return bad("--budget-ms: '%s' is not a number in 0.05..1000", optarg);
			break;
		case O_HOLD:
			if (rd_parse_double(optarg, 0, 10000, &c->hold_ms))
				return bad("--hold-ms: '%s' is not a number in 0..10000", optarg);
			break;
		case O_SOLVER:
			c->solver = rd_parse_solver(optarg);
			if (c->solver < 0)
				return bad("--solver: '%s' is not fast or paper", optarg);
			break;
		case O_PAPER: c->solver = 1; break;
		case O_MAXSUB: {
			long v;
			if (rd_parse_long(optarg, 0, 4096, &v))
				return bad("--max-subscribers: '%s' is not an integer in 0..4096", optarg);
			c->max_subscribers = (int)v;
			break;
		}
		case O_BUSY: {
			long v;
			if (rd_parse_long(optarg, 0, 1000000, &v))
				return bad("--busy-poll-us: '%s' is not an integer in 0..1000000", optarg);
			c->busy_poll_us = (int)v;
			break;
		}
		case O_CPUS: {
			cpu_set_t set;
			if (rd_parse_cpus(optarg, &set))
				return bad("--cpu-affinity: '%s' is not a CPU list (e.g. 2 or 0,2-3)",
					   optarg);
			c->cpu_affinity = optarg;
			break;
		}
		case O_FIFO: {
			long v;
			if (rd_parse_long(optarg, 1, 99, &v))
				return bad("--sched-fifo: '%s' is not an integer in 1..99", optarg);
			c->sched_fifo = (int)v;
			break;
		}
		case O_MLOCK: c->mlockall = 1; break;
		case O_LOGLEVEL:
			c->log_level = rd_log_parse_level(optarg);
			if (c->log_level < 0)
				return bad("--log-level: '%s' is not error, warning, notice, info or debug",
					   optarg);
			break;
		case 'h': fputs(usage_text, stdout); exit(0);
		case 'V': printf("retargetd %s\n", RD_VERSION); exit(0);
		case ':': return bad("option '%s' needs an argument", argv[optind - 1]);
		default: return bad("unknown option '%s'", argv[optind - 1]);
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
	rd_log_init(cli.log_level >= 0 ? (rd_level)cli.log_level : RD_LOG_INFO);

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
