#include "rd_settings.h"

#include <sched.h>
#include <stdint.h>
#include <string.h>

#include "rd_config_types.h"
#include "rd_log.h"
#include "rd_parse.h"

_Static_assert(RD_S_COUNT_ <= RD_MAX_SETTINGS, "rd_cli.set has a slot per setting");

#define F(field) offsetof(rd_config, field), sizeof(((rd_config *)0)->field)
#define GRP_PROFILE                                                                                \
	"Default profile (as the retarget tool; together they replace the config's\n"              \
	"[profile default]):"
#define GRP_RT                                                                                     \
	"Real-time (all off by default, also [daemon] cpu_affinity, sched_fifo and\n"              \
	"mlockall; what cannot be had is logged, and the daemon runs on without it):"

/* In the order of --help and the man pages. */
const rd_setting rd_settings[RD_S_COUNT_] = {
    [RD_S_CONFIG] =
        {NULL, "config", 'c', "FILE", RD_T_CLI, 0, 0, RD_DEFAULT_CONFIG, 0, 0, "",
         "INI configuration (a missing default file means the embedded defaults)",
         "INI configuration, see\n.BR retargetd.conf (5);\na missing default file means the "
         "embedded defaults."},
    [RD_S_LISTEN] = {"listen", "listen", 'l', "HOST:PORT", RD_T_STRING, 0, 0, RD_DEFAULT_LISTEN,
                     F(listen), "",
                     "UDP address for senders and subscribers ([V6ADDR]:PORT for IPv6)",
                     "UDP address for senders and subscribers ([V6ADDR]:PORT for IPv6). Not used\n"
                     "when systemd hands the daemon a socket (retargetd.socket)."},
    [RD_S_CONTROL] = {"control", "control", 0, "PATH", RD_T_STRING, 1, 0, RD_DEFAULT_CONTROL,
                      F(control), "", "control socket for retargetctl", NULL},
    [RD_S_TARGET] = {NULL, "target", 't', "TGT.bvh", RD_T_CLI, 0, 0, NULL, 0, 0, GRP_PROFILE,
                     "retarget onto TGT.bvh's HIERARCHY, joints by name (or AVATAR.vrm/.glb/.gltf: "
                     "its humanoid skeleton, VRM bone names, metres)",
                     "retarget onto TGT.bvh's HIERARCHY, joints matched by name; or onto an\n"
                     "avatar's (.vrm, .glb, .gltf) humanoid skeleton, joints named as its VRM\n"
                     "bones (see\n.BR retargetd.conf (5))."},
    [RD_S_MAP] = {NULL, "map", 'm', "MAP", RD_T_CLI, 0, 0, NULL, 0, 0, GRP_PROFILE,
                  "joint-name map, one 'SOURCE TARGET' per line", NULL},
    [RD_S_SCALE] = {NULL, "scale", 's', "NAME=F", RD_T_CLI, 0, 0, NULL, 0, 0, GRP_PROFILE,
                    "multiply the bones leaving joint NAME (a glob) by F; repeatable, applied in "
                    "order",
                    "multiply the bones leaving joint NAME (a glob) by F; repeatable, applied in\n"
                    "order. Together \\-\\-target, \\-\\-map and \\-\\-scale replace the "
                    "configuration's\n[profile default]."},
    [RD_S_BUDGET_MS] = {"budget_ms", "budget-ms", 0, "X", RD_T_DOUBLE, 0.05, 1000, "5",
                        F(budget_ms), "Limits:", "receive-to-publish budget per frame, in ms",
                        NULL},
    [RD_S_HOLD_MS] =
        {"hold_ms", "hold-ms", 0, "X", RD_T_DOUBLE, 0, 10000, "100", F(hold_ms), "Limits:",
         "distance streams: a measured pair missing from a frame keeps its last value "
         "this long (ms)",
         "distance streams (sensor suits): a measured pair missing from a frame keeps\n"
         "its (tracked) value this long (ms), then drops out until measured again (the\n"
         "protocol's \"Distance streams\"); counted in frames of the stream's announced\n"
         "frame time (a device's rate_hz) when it has one. A reload applies it to every\n"
         "stream."},
    [RD_S_MAX_SUBSCRIBERS] = {"max_subscribers", "max-subscribers", 0, "N", RD_T_INT, 0, 4096, "64",
                              F(max_subscribers), "Limits:", "subscriptions kept at most", NULL},
    [RD_S_MAX_STREAMS] = {"max_streams", NULL, 0, "N", RD_T_INT, 1, 1024, "64", F(max_streams), "",
                          "streams kept at most (at the next start only)", NULL},
    [RD_S_SUBSCRIBER_TIMEOUT_MS] = {"subscriber_timeout_ms", NULL, 0, "MS", RD_T_INT, 100, 3600000,
                                    "3000", F(subscriber_timeout_ms), "",
                                    "a subscription expires this long after its last heartbeat",
                                    NULL},
    [RD_S_STREAM_TIMEOUT_MS] = {"stream_timeout_ms", NULL, 0, "MS", RD_T_INT, 100, 86400000,
                                "10000", F(stream_timeout_ms), "",
                                "a silent stream is retired after this long", NULL},
    [RD_S_SOURCE_RATE] = {"source_rate", NULL, 0, "N", RD_T_INT, 1, 100000000, "20000",
                          F(source_rate), "",
                          "per-source token bucket: datagrams per second a source may send", NULL},
    [RD_S_SOURCE_BURST] = {"source_burst", NULL, 0, "N", RD_T_INT, 1, 100000000, "4000",
                           F(source_burst), "", "per-source token bucket: its depth (a burst)",
                           NULL},
    [RD_S_SOLVER] = {"solver", "solver", 0, "fast|paper", RD_T_SOLVER, 0, 0, "fast",
                     F(solver_paper), "Solver:",
                     "fast: L-BFGS preconditioned by the pairs' Gauss-Newton matrix, temporal "
                     "term, contact weights (README \"Speed\"); paper: the paper's exact method, "
                     "plain spectral gradient with the Zhang-Hager line search, eq. 6 weights only",
                     "the solver every stream uses. fast: limited-memory BFGS preconditioned by\n"
                     "the weighted pairs' Gauss-Newton matrix, with the temporal term and the\n"
                     "contact weights (the README's \"Speed\" section). paper: the paper's exact\n"
                     "method, the plain spectral gradient with the Zhang-Hager line search on the\n"
                     "eq. 6 weights. A reload that changes it gives every stream a cold start."},
    [RD_S_PAPER] = {NULL, "paper", 0, NULL, RD_T_CLI, 0, 0, NULL, 0, 0,
                    "Solver:", "the same as --solver paper", "the same as \\-\\-solver paper."},
    [RD_S_LOG_LEVEL] = {"log_level", "log-level", 0, "L", RD_T_LEVEL, 0, 0, "info", F(log_level),
                        "Solver:", "error, warning, notice, info or debug", NULL},
    [RD_S_BUSY_POLL_US] = {"busy_poll_us", "busy-poll-us", 0, "N", RD_T_INT, 0, 1000000, "0",
                           F(busy_poll_us), "Solver:",
                           "after each event, poll for N microseconds before sleeping: a CPU "
                           "for lower latency",
                           NULL},
    [RD_S_CPU_AFFINITY] = {"cpu_affinity", "cpu-affinity", 0, "LIST", RD_T_CPUS, 0, 0, "",
                           F(cpu_affinity), GRP_RT,
                           "pin the daemon to these CPUs (e.g. 1 or 0,2-3; empty: any; the ones "
                           "this machine has: /sys/devices/system/cpu/online)",
                           "pin the daemon to these CPUs (\"1\", \"0,2\\-3\"; empty: any; at the "
                           "next start only), numbered from 0: the ones this machine has are in\n"
                           ".I /sys/devices/system/cpu/online\n"
                           "(0\\-1 on a two-CPU machine). A CPU that is not there is named in a "
                           "warning\nwith the ones that are."},
    [RD_S_SCHED_FIFO] =
        {"sched_fifo", "sched-fifo", 0, "PRIO", RD_T_INT, 0, 99, "0", F(sched_fifo), GRP_RT,
         "run SCHED_FIFO at priority PRIO (1..99; 0: the normal scheduler); "
         "needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least PRIO",
         "run SCHED_FIFO at priority PRIO (1..99; 0 keeps the normal scheduler);\n"
         "needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least PRIO (at the next start\n"
         "only)."},
    [RD_S_MLOCKALL] = {"mlockall", "mlockall", 0, NULL, RD_T_BOOL, 0, 0, "no", F(mlockall), GRP_RT,
                       "lock all memory (mlockall); needs CAP_IPC_LOCK or a large enough "
                       "RLIMIT_MEMLOCK",
                       "lock all memory (mlockall); needs CAP_IPC_LOCK or a large enough\n"
                       "RLIMIT_MEMLOCK (at the next start only)."},
    [RD_S_VMC_OUT] =
        {"vmc_out", "vmc-out", 0, "HOST:PORT", RD_T_STRING, 0, 0, "", F(vmc_out), "Outputs:",
         "also send every stream's pose to a VMC Marionette (VSeeFace, Warudo, ...; its "
         "port is usually 39539); empty: none ([vmc-out NAME] sections add more)",
         "also send every stream's pose over the VMC protocol (OSC) to a Marionette at\n"
         "HOST:PORT (VSeeFace, VirtualMotionCapture, Warudo, VNyan; their port is usually\n"
         "39539): the root and the target's humanoid bones by their Unity names, one\n"
         "bundle per frame. Empty: none. [vmc\\-out NAME] sections (see\n"
         ".BR retargetd.conf (5))\nadd Marionettes for some streams or profiles."},
    [RD_S_HELP] = {NULL, "help", 'h', NULL, RD_T_CLI, 0, 0, NULL, 0, 0, "",
                   "print the options and exit", NULL},
    [RD_S_VERSION] = {NULL, "version", 'V', NULL, RD_T_CLI, 0, 0, NULL, 0, 0, "",
                      "print the version and exit", NULL},
};

int rd_setting_by_key(const char *key)
{
	for (int i = 0; i < RD_S_COUNT_; i++)
		if (rd_settings[i].key && !strcmp(rd_settings[i].key, key))
			return i;
	return -1;
}

static int yesno(const char *v)
{
	if (!strcmp(v, "yes") || !strcmp(v, "true") || !strcmp(v, "1"))
		return 1;
	if (!strcmp(v, "no") || !strcmp(v, "false") || !strcmp(v, "0"))
		return 0;
	return -1;
}

int rd_setting_apply(rd_config *c, int id, const char *v, char *msg, size_t cap)
{
	const rd_setting *s = &rd_settings[id];
	char *field = (char *)c + s->offset;
	long l;
	double x;
	int k;
	switch (s->type) {
	case RD_T_STRING:
		if (strlen(v) >= s->size || (s->lo > 0 && !*v)) {
			snprintf(msg, cap, "'%s' is %s", v,
			         s->lo > 0 ? "empty or too long" : "too long");
			return -1;
		}
		memcpy(field, v, strlen(v) + 1);
		return 0;
	case RD_T_CPUS: {
		cpu_set_t set;
		if (strlen(v) >= s->size || (*v && rd_parse_cpus(v, &set))) {
			snprintf(msg, cap, "'%s' is not a CPU list (e.g. 2 or 0,2-3)", v);
			return -1;
		}
		memcpy(field, v, strlen(v) + 1);
		return 0;
	}
	case RD_T_INT:
		if (rd_parse_long(v, (long)s->lo, (long)s->hi, &l)) {
			snprintf(msg, cap, "'%s' is not an integer in %ld..%ld", v, (long)s->lo,
			         (long)s->hi);
			return -1;
		}
		*(int *)field = (int)l;
		return 0;
	case RD_T_DOUBLE:
		if (rd_parse_double(v, s->lo, s->hi, &x)) {
			snprintf(msg, cap, "'%s' is not a number in %g..%g", v, s->lo, s->hi);
			return -1;
		}
		*(double *)field = x;
		return 0;
	case RD_T_BOOL:
		if ((k = yesno(v)) < 0) {
			snprintf(msg, cap, "'%s' is not yes or no", v);
			return -1;
		}
		*(int *)field = k;
		return 0;
	case RD_T_SOLVER:
		if ((k = rd_parse_solver(v)) < 0) {
			snprintf(msg, cap, "'%s' is not fast or paper", v);
			return -1;
		}
		*(int *)field = k;
		return 0;
	case RD_T_LEVEL:
		if ((k = rd_log_parse_level(v)) < 0) {
			snprintf(msg, cap, "'%s' is not error, warning, notice, info or debug", v);
			return -1;
		}
		*(int *)field = k;
		return 0;
	case RD_T_CLI: break;
	}
	snprintf(msg, cap, "not a configuration setting");
	return -1;
}

void rd_settings_defaults(rd_config *c)
{
	char msg[256];
	for (int i = 0; i < RD_S_COUNT_; i++)
		if (rd_settings[i].key && rd_settings[i].def)
			rd_setting_apply(c, i, rd_settings[i].def, msg, sizeof msg);
}

/* ------------------------------------------------------------ --help */

/* Words of text from column col on, lines of at most 79 columns, each
 * continuation line indented to ind. */
static void wrap(FILE *f, int col, int ind, const char *text)
{
	const char *p = text;
	while (*p) {
		while (*p == ' ')
			p++;
		size_t w = strcspn(p, " ");
		if (col > ind && col + 1 + (int)w > 79) {
			fprintf(f, "\n%*s", ind, "");
			col = ind;
		} else if (col > ind) {
			fputc(' ', f);
			col++;
		}
		fwrite(p, 1, w, f);
		col += (int)w;
		p += w;
	}
	fputc('\n', f);
}

void rd_settings_help(FILE *f)
{
	const char *group = "";
	for (int i = 0; i < RD_S_COUNT_; i++) {
		const rd_setting *s = &rd_settings[i];
		if (!s->flag)
			continue;
		if (strcmp(s->group, group)) {
			group = s->group;
			if (*group)
				fprintf(f, "%s\n", group);
		}
		char lead[96];
		int n = snprintf(lead, sizeof lead, "  %s%c%s--%s%s%s", s->shortopt ? "-" : "    ",
		                 s->shortopt ? s->shortopt : ' ', s->shortopt ? ", " : "", s->flag,
		                 s->metavar ? " " : "", s->metavar ? s->metavar : "");
		if (!s->shortopt) /* "      --flag": the short option's columns */
			n = snprintf(lead, sizeof lead, "      --%s%s%s", s->flag,
			             s->metavar ? " " : "", s->metavar ? s->metavar : "");
		char text[1024];
		if (s->def && *s->def)
			snprintf(text, sizeof text, "%s (default %s)", s->help, s->def);
		else
			snprintf(text, sizeof text, "%s", s->help);
		fputs(lead, f);
		int col = n;
		if (col < 25) {
			fprintf(f, "%*s", 25 - col, "");
			col = 25;
		} else {
			fprintf(f, "\n%25s", "");
			col = 25;
		}
		wrap(f, col - 1, 25, text);
	}
}

/* ------------------------------------------------------------ man pages */

/* "--busy-poll-us" as roff: every '-' escaped. */
static void roff_dashes(FILE *f, const char *s)
{
	for (; *s; s++) {
		if (*s == '-')
			fputc('\\', f);
		fputc(*s, f);
	}
}

static void man_default(FILE *f, const rd_setting *s)
{
	if (!s->def)
		return;
	if (!*s->def)
		fprintf(f, "Default: empty.\n");
	else if (s->def[0] == '/')
		fprintf(f, "Default:\n.IR %s .\n", s->def);
	else
		fprintf(f, "Default: %s.\n", s->def);
}

static void man_range(FILE *f, const rd_setting *s)
{
	if (s->type == RD_T_INT)
		fprintf(f, "An integer in %ld..%ld.\n", (long)s->lo, (long)s->hi);
	else if (s->type == RD_T_DOUBLE)
		fprintf(f, "A number in %g..%g.\n", s->lo, s->hi);
}

static void man_text(FILE *f, const rd_setting *s)
{
	const char *t = s->doc ? s->doc : s->help;
	if (s->doc)
		fprintf(f, "%s\n", t);
	else {
		/* a help line made a sentence; "--x" becomes roff dashes */
		for (const char *p = t; *p; p++) {
			if (*p == '-' && p[1] == '-')
				fputc('\\', f);
			fputc(*p, f);
		}
		fprintf(f, ".\n");
	}
}

void rd_settings_man(FILE *f, int section)
{
	for (int i = 0; i < RD_S_COUNT_; i++) {
		const rd_setting *s = &rd_settings[i];
		if (section == 8 ? !s->flag : !s->key)
			continue;
		fprintf(f, ".TP\n");
		if (section == 8) {
			if (s->shortopt) {
				fprintf(f, ".BR \\-%c \", \" \\-\\-", s->shortopt);
				roff_dashes(f, s->flag);
				if (s->metavar)
					fprintf(f, " \" \\fI%s\\fR\"", s->metavar);
				fputc('\n', f);
			} else if (s->metavar) {
				fprintf(f, ".BI \\-\\-");
				roff_dashes(f, s->flag);
				fprintf(f, " \" %s\"\n", s->metavar);
			} else {
				fprintf(f, ".B \\-\\-");
				roff_dashes(f, s->flag);
				fputc('\n', f);
			}
		} else {
			fprintf(f, ".BI %s \" = %s\"\n", s->key,
			        s->type == RD_T_BOOL ? "yes|no" : s->metavar);
		}
		man_text(f, s);
		if (section == 5 && s->flag) {
			fprintf(f, "Also \\-\\-");
			roff_dashes(f, s->flag);
			fprintf(f, " on the command line.\n");
		}
		if (section == 8 && s->key)
			fprintf(f, "Also the configuration key\n.BR %s .\n", s->key);
		man_range(f, s);
		man_default(f, s);
	}
}
