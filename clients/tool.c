/* The command-line tools' shared helpers (tool.h). */
#include "tool.h"

#include <errno.h>
#include <getopt.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char *prog = "retarget";

void tool_set_name(const char *name)
{
	prog = name;
}

const char *tool_name(void)
{
	return prog;
}

int tool_bad(const char *fmt, const char *a)
{
	fprintf(stderr, "%s: ", prog);
	fprintf(stderr, fmt, a);
	fprintf(stderr, "\nTry '%s --help'.\n", prog);
	return EXIT_BADINPUT;
}

int tool_bad_option(int c, char **argv)
{
	if (c == ':')
		return tool_bad("option '%s' needs an argument", argv[optind - 1]);
	return tool_bad("unknown option '%s'", argv[optind - 1]);
}

void tool_help(const char *usage)
{
	fputs(usage, stdout);
	exit(0);
}

void tool_version(const char *version)
{
	printf("%s (retargetd) %s\n", prog, version);
	exit(0);
}

int tool_parse_int(const char *s, int *v)
{
	long l;
	if (tool_parse_long(s, 0, &l) || l > INT_MAX)
		return -1;
	*v = (int)l;
	return 0;
}

int tool_parse_long(const char *s, long min, long *v)
{
	char *e;
	errno = 0;
	long l = strtol(s, &e, 10);
	if (!*s || *e || errno || l < min)
		return -1;
	*v = l;
	return 0;
}

int tool_parse_double(const char *s, double *v)
{
	char *e;
	errno = 0;
	double d = strtod(s, &e);
	if (!*s || *e || errno || !isfinite(d))
		return -1;
	*v = d;
	return 0;
}

int tool_parse_u64(const char *s, int base, unsigned long long *v)
{
	char *e;
	errno = 0;
	unsigned long long u = strtoull(s, &e, base);
	if (!*s || *e || errno || s[0] == '-')
		return -1;
	*v = u;
	return 0;
}

volatile sig_atomic_t tool_stop;

static void on_stop(int sig)
{
	(void)sig;
	tool_stop = 1;
}

void tool_catch_stop(void)
{
	struct sigaction sa;
	memset(&sa, 0, sizeof sa);
	sa.sa_handler = on_stop;
	sigemptyset(&sa.sa_mask);
	sigaction(SIGINT, &sa, NULL);
	sigaction(SIGTERM, &sa, NULL);
}
