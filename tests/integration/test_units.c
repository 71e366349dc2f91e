/* The daemon's self-contained modules, without sockets: histogram
 * quantiles, cookies, configuration (defaults, file, command line, errors
 * with their line), HOST:PORT parsing. */
#include <arpa/inet.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "rd_config.h"
#include "rd_settings.h"
#include "rd_cookie.h"
#include "rd_hist.h"
#include "rd_log.h"
#include "rdt.h"

static void hist(void)
{
	static rd_hist h;
	rd_hist_reset(&h);
	RDT_CHECK(rd_hist_quantile(&h, 0.5) == 0, "empty histogram");
	for (int i = 1; i <= 1000; i++)
		rd_hist_add(&h, i); /* 1 .. 1000 us */
	double p50 = rd_hist_quantile(&h, 0.5), p99 = rd_hist_quantile(&h, 0.99);
	RDT_CHECK(fabs(p50 - 500) <= 500 * 0.04, "p50 %.1f", p50);
	RDT_CHECK(fabs(p99 - 990) <= 990 * 0.04, "p99 %.1f", p99);
	RDT_CHECK(rd_hist_quantile(&h, 1) == 1000, "max %.1f", rd_hist_quantile(&h, 1));
	rd_hist_reset(&h);
	for (int i = 0; i < 100; i++)
		rd_hist_add(&h, 10.5);
	RDT_CHECK(rd_hist_quantile(&h, 0.99) == 10.5, "below the bucket top: the max");
	rd_hist_add(&h, 1e12); /* past the last octave */
	rd_hist_add(&h, -5);   /* clock skew */
	rd_hist_add(&h, NAN);
	RDT_CHECK(h.n == 103, "every sample counted");
}

static void cookie(void)
{
	rd_cookie_jar j;
	rt_err err;
	RDT_CHECK(rd_cookie_init(&j, 1000, &err) == 0, "init");
	struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons(4000)};
	inet_pton(AF_INET, "127.0.0.1", &a.sin_addr);
	struct sockaddr_in b = a;
	b.sin_port = htons(4001);
	const struct sockaddr *pa = (const struct sockaddr *)&a, *pb = (const struct sockaddr *)&b;
	uint64_t c = rd_cookie_make(&j, pa, sizeof a, 1000);
	RDT_CHECK(c != 0, "never 0");
	RDT_CHECK(rd_cookie_check(&j, pa, sizeof a, 1000, c), "valid now");
	RDT_CHECK(!rd_cookie_check(&j, pb, sizeof b, 1000, c), "another port");
	RDT_CHECK(!rd_cookie_check(&j, pa, sizeof a, 1000, c ^ 1), "another value");
	RDT_CHECK(!rd_cookie_check(&j, pa, sizeof a, 1000, 0), "0");
	RDT_CHECK(rd_cookie_check(&j, pa, sizeof a, 1000 + RD_COOKIE_BUCKET_S, c), "next bucket");
	RDT_CHECK(!rd_cookie_check(&j, pa, sizeof a, 1000 + 3 * RD_COOKIE_BUCKET_S, c), "expired");
	/* rotation: the previous secret still counts once */
	rd_cookie_tick(&j, 1000 + RD_COOKIE_ROTATE_S);
	uint64_t c2 = rd_cookie_make(&j, pa, sizeof a, 1000 + RD_COOKIE_ROTATE_S);
	RDT_CHECK(c2 != c, "a new secret makes another cookie");
	RDT_CHECK(rd_cookie_check(&j, pa, sizeof a, 1000 + RD_COOKIE_ROTATE_S, c2), "new cookie");
	/* SipHash-2-4 reference vector: key 00..0f, message 00..0e */
	uint64_t k[2] = {0x0706050403020100ull, 0x0f0e0d0c0b0a0908ull};
	unsigned char m[15];
	for (int i = 0; i < 15; i++)
		m[i] = (unsigned char)i;
	RDT_CHECK(rd_siphash(k, m, 15) == 0xa129ca6149be45e5ull, "SipHash-2-4 test vector");
}

static const char *write_tmp(const char *text)
{
	static char path[64];
	snprintf(path, sizeof path, "/tmp/rdt-units-%d.conf", (int)getpid());
	FILE *f = fopen(path, "w");
	fputs(text, f);
	fclose(f);
	return path;
}

static void config(void)
{
	static rd_config c;
	rd_cli cli;
	rt_err err;
	rd_cli_init(&cli);
	cli.config = "/dev/null";
	RDT_CHECK(rd_config_build(&c, &cli, &err) == 0, "empty config: %s", err.msg);
	RDT_CHECK(!strcmp(c.listen, "127.0.0.1:7650") && c.max_subscribers == 64 &&
			  c.subscriber_timeout_ms == 3000 && c.stream_timeout_ms == 10000 &&
			  c.budget_ms == 5 && c.hold_ms == 100 && !c.solver_paper && c.nprofiles == 1 &&
			  !c.profiles[0].target[0],
		  "embedded defaults");

	cli.config = write_tmp("# a comment\n[daemon]\nlisten = 127.0.0.1:9000\nbudget_ms = 4.5\n"
			       "hold_ms = 250\nsolver = paper\nmax_subscribers = 8\nlog_level = debug\nbusy_poll_us = 500\n\n[profile long]\n"
			       "scale = LeftForeArm=1.5 RightForeArm=1.5\nscale = Head=0.9\n\n"
			       "[profile default]\nscale = *Leg=1.1\n\n[stream a1]\nprofile = long\n");
	RDT_CHECK(rd_config_build(&c, &cli, &err) == 0, "a full config: %s", err.msg);
	RDT_CHECK(!strcmp(c.listen, "127.0.0.1:9000") && c.budget_ms == 4.5 && c.hold_ms == 250 && c.solver_paper &&
			  c.max_subscribers == 8 && c.log_level == RD_LOG_DEBUG && c.busy_poll_us == 500,
		  "[daemon] read");
	const rd_profile_def *p = rd_config_profile_for(&c, "a1");
	RDT_CHECK(p && !strcmp(p->name, "long") && p->nscales == 3 &&
			  !strcmp(p->scales[2], "Head=0.9"),
		  "[profile long] and [stream a1]");
	p = rd_config_profile_for(&c, "other");
	RDT_CHECK(p == &c.profiles[0] && p->nscales == 1, "other streams: [profile default]");

	/* the command line wins; --scale replaces the default profile */
	cli.set[RD_S_LISTEN] = "127.0.0.1:9100";
	cli.set[RD_S_BUDGET_MS] = "3";
	cli.set[RD_S_HOLD_MS] = "0";
	cli.set[RD_S_SOLVER] = "fast";
	cli.scales[cli.nscales++] = "*ForeArm=1.35";
	RDT_CHECK(rd_config_build(&c, &cli, &err) == 0, "with flags: %s", err.msg);
	RDT_CHECK(!strcmp(c.listen, "127.0.0.1:9100") && c.budget_ms == 3 && c.hold_ms == 0 && !c.solver_paper &&
			  c.profiles[0].nscales == 1 && !strcmp(c.profiles[0].scales[0], "*ForeArm=1.35"),
		  "flags override the file");

	static const struct {
		const char *text, *want;
	} bad[] = {
		{"[daemon]\nbudget = 5\n", ":2: [daemon]: unknown key 'budget'"},
		{"[daemon]\n\nmax_subscribers = many\n", ":3: [daemon] max_subscribers"},
		{"[daemon]\nbudget_ms = 0\n", ":2: [daemon] budget_ms"},
		{"[daemon]\nhold_ms = -1\n", ":2: [daemon] hold_ms"},
		{"[daemon]\nsolver = slow\n", ":2: [daemon] solver: 'slow' is not fast or paper"},
		{"[daemon]\nbusy_poll_us = -1\n", ":2: [daemon] busy_poll_us"},
		{"[demon]\nx = 1\n", ":2: unknown section [demon]"},
		{"[profile p]\nscale = Arm\n", ":2: [profile p] scale: 'Arm'"},
		{"[profile p]\nscale = Arm=-1\n", ":2: [profile p] scale"},
		{"[profile p]\nmap = x.map\n", "[profile p]: map needs a target"},
		{"[stream s]\nprofile = nope\n", "[stream s]: profile 'nope' is not defined"},
		{"[daemon]\nlisten = 127.0.0.1:99999\n", "port is not a number"},
		{"not an ini line\n", ":1: syntax error"},
	};
	rd_cli_init(&cli);
	for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
		cli.config = write_tmp(bad[i].text);
		int rc = rd_config_build(&c, &cli, &err);
		RDT_CHECK(rc != 0 && strstr(err.msg, bad[i].want), "bad config %zu: got '%s', want '%s'",
			  i, rc ? err.msg : "(accepted)", bad[i].want);
	}
	cli.config = "/nonexistent/retargetd.conf";
	RDT_CHECK(rd_config_build(&c, &cli, &err) != 0 && strstr(err.msg, "nonexistent"),
		  "an explicit config that is missing");
	unlink(write_tmp(""));
}

/* Config that cannot silently lie (libinih cut lines over ~199 bytes and
 * section names over ~41, and handed an indented line to the handler as a
 * new value of the key before it): every case either works or is an error
 * naming the file and the line. */
static void config_lines(void)
{
	static rd_config c;
	rd_cli cli;
	rt_err err;
	rd_cli_init(&cli);
	static char text[200000];

	/* a path of 900 bytes is read whole (the handler allows 1023) */
	char path[901];
	memset(path, 'a', 900);
	path[0] = '/';
	path[900] = 0;
	snprintf(text, sizeof text, "[profile p]\ntarget = %s\n", path);
	cli.config = write_tmp(text);
	RDT_CHECK(rd_config_build(&c, &cli, &err) == 0, "a 912-byte line: %s", err.msg);
	const rd_profile_def *p = rd_config_find_profile(&c, "p");
	RDT_CHECK(p && strlen(p->target) == 900 && !strcmp(p->target, path),
		  "a 900-byte target path read whole (got %zu bytes)", p ? strlen(p->target) : 0);

	/* names of 63 bytes (the limit) in [profile] and [stream] sections */
	char name[64];
	memset(name, 'n', 63);
	name[63] = 0;
	snprintf(text, sizeof text, "[profile %s]\nscale = Head=0.9\n\n[stream %s]\nprofile = %s\n",
		 name, name, name);
	cli.config = write_tmp(text);
	RDT_CHECK(rd_config_build(&c, &cli, &err) == 0, "63-byte names: %s", err.msg);
	p = rd_config_profile_for(&c, name);
	RDT_CHECK(p && !strcmp(p->name, name) && p->nscales == 1,
		  "a 63-byte [stream] name matches its stream and its 63-byte profile");

	/* one byte more is an error naming the line, not a name cut short */
	snprintf(text, sizeof text, "# names\n[profile %sX]\nscale = Head=0.9\n", name);
	cli.config = write_tmp(text);
	RDT_CHECK(rd_config_build(&c, &cli, &err) != 0 && strstr(err.msg, ":3: [profile ") &&
			  strstr(err.msg, "longer than 63 bytes"),
		  "a 64-byte profile name: %s", err.msg);
	snprintf(text, sizeof text, "[stream %sX]\nprofile = default\n", name);
	cli.config = write_tmp(text);
	RDT_CHECK(rd_config_build(&c, &cli, &err) != 0 && strstr(err.msg, ":2: [stream ") &&
			  strstr(err.msg, "longer than 63 bytes"),
		  "a 64-byte stream name: %s", err.msg);

	/* continuation lines: lists are joined, single values refuse them */
	cli.config = write_tmp("[profile p]\nscale = LeftForeArm=1.5\n  RightForeArm=1.5\n"
			       "  ; a comment inside the list\n\tHead=0.9\n");
	RDT_CHECK(rd_config_build(&c, &cli, &err) == 0, "scale over three lines: %s", err.msg);
	p = rd_config_find_profile(&c, "p");
	RDT_CHECK(p && p->nscales == 3 && !strcmp(p->scales[0], "LeftForeArm=1.5") &&
			  !strcmp(p->scales[1], "RightForeArm=1.5") && !strcmp(p->scales[2], "Head=0.9"),
		  "scale continued: every line's items, in order (got %d)", p ? p->nscales : -1);
	cli.config = write_tmp("[device suit]\nmatch = 1209:7650\nskeleton = /x.bvh\nunits = cm\n"
			       "nodes = Hips Spine\n    Head\n    LeftHand RightHand\n"
			       "anchors = 0 0 0\n  1 0 0\n");
	RDT_CHECK(rd_config_build(&c, &cli, &err) == 0, "nodes over three lines: %s", err.msg);
	RDT_CHECK(c.devices.ndevices == 1 &&
			  !strcmp(c.devices.dev[0].nodes, "Hips Spine Head LeftHand RightHand") &&
			  !strcmp(c.devices.dev[0].anchors, "0 0 0 1 0 0"),
		  "nodes and anchors continued: joined (got '%s' / '%s')", c.devices.dev[0].nodes,
		  c.devices.dev[0].anchors);
	static const struct {
		const char *text, *want;
	} cont[] = {
		{"[profile p]\ntarget = /a.bvh\n  /b.bvh\n", ":2: [profile p] target: continued on 1 indented line"},
		{"[profile p]\ntarget = /a.bvh\nmap = /a.map\n  /b.map\n  /c.map\n",
		 ":3: [profile p] map: continued on 2 indented lines"},
		{"[daemon]\nlisten = 127.0.0.1:9000\n  budget_ms = 4\n", ":2: [daemon] listen: continued"},
		{"[stream s]\nprofile = default\n  other\n", ":2: [stream s] profile: continued"},
		{"[device d]\nskeleton = /a.bvh\n /b.bvh\n", ":2: [device d] skeleton: continued"},
		{"[daemon] junk\n", ":1: text after the section's ']'"},
		{"[daemon\n", ":1: section line without ']'"},
	};
	for (size_t i = 0; i < sizeof cont / sizeof cont[0]; i++) {
		cli.config = write_tmp(cont[i].text);
		int rc = rd_config_build(&c, &cli, &err);
		RDT_CHECK(rc != 0 && strstr(err.msg, cont[i].want), "continued %zu: got '%s', want '%s'",
			  i, rc ? err.msg : "(accepted)", cont[i].want);
	}
	/* an indented key after a blank line is a key of its own */
	cli.config = write_tmp("[daemon]\n  listen = 127.0.0.1:9001\n\n  budget_ms = 4\n");
	RDT_CHECK(rd_config_build(&c, &cli, &err) == 0 && !strcmp(c.listen, "127.0.0.1:9001") &&
			  c.budget_ms == 4,
		  "indented keys after a key or a blank line: %s", err.msg);

	/* a line over the reader's limit, and a NUL byte: errors with the line */
	size_t n = 0;
	n += (size_t)snprintf(text, sizeof text, "[profile p]\ntarget = /");
	memset(text + n, 'b', 70000);
	n += 70000;
	memcpy(text + n, "\n", 2);
	cli.config = write_tmp(text);
	RDT_CHECK(rd_config_build(&c, &cli, &err) != 0 && strstr(err.msg, ":2: line longer than 65536"),
		  "a 70 kB line: %s", err.msg);
	FILE *f = fopen(write_tmp(""), "w");
	fputs("[daemon]\n", f);
	fwrite("budget_ms = 4\0junk\n", 1, 20, f);
	fclose(f);
	RDT_CHECK(rd_config_build(&c, &cli, &err) != 0 && strstr(err.msg, ":2: NUL byte"),
		  "a NUL byte: %s", err.msg);
	/* a byte order mark is not part of the first section's name */
	cli.config = write_tmp("\xEF\xBB\xBF[daemon]\nbudget_ms = 4\n");
	RDT_CHECK(rd_config_build(&c, &cli, &err) == 0 && c.budget_ms == 4, "a UTF-8 BOM: %s",
		  err.msg);
	unlink(write_tmp(""));
}

static void hostport(void)
{
	char h[64], p[16];
	rt_err err;
	RDT_CHECK(!rd_split_hostport("127.0.0.1:7650", h, sizeof h, p, sizeof p, &err) &&
			  !strcmp(h, "127.0.0.1") && !strcmp(p, "7650"),
		  "v4");
	RDT_CHECK(!rd_split_hostport("[::1]:7651", h, sizeof h, p, sizeof p, &err) &&
			  !strcmp(h, "::1") && !strcmp(p, "7651"),
		  "v6");
	RDT_CHECK(!rd_split_hostport("7652", h, sizeof h, p, sizeof p, &err) && !h[0] &&
			  !strcmp(p, "7652"),
		  "port only");
	RDT_CHECK(rd_split_hostport("host:", h, sizeof h, p, sizeof p, &err), "no port");
	RDT_CHECK(rd_split_hostport("[::1]7650", h, sizeof h, p, sizeof p, &err), "bad v6");
	RDT_CHECK(rd_split_hostport("h:0", h, sizeof h, p, sizeof p, &err), "port 0");
}

int main(void)
{
	rd_log_init(RD_LOG_ERR);
	hist();
	cookie();
	config();
	config_lines();
	hostport();
	if (rdt_failures)
		fprintf(stderr, "%d failures\n", rdt_failures);
	return rdt_failures ? 1 : 0;
}
