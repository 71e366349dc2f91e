#include "rd_parse.h"

#include <errno.h>
#include <math.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int rd_parse_cpus(const char *s, void *set_)
{
	cpu_set_t *set = set_;
	CPU_ZERO(set);
	if (!s || !*s)
		return -1;
	const char *p = s;
	while (*p) {
		char *e;
		errno = 0;
		long a = strtol(p, &e, 10);
		if (e == p || errno || a < 0 || a >= CPU_SETSIZE)
			return -1;
		long b = a;
		p = e;
		if (*p == '-') {
			p++;
			b = strtol(p, &e, 10);
			if (e == p || errno || b < a || b >= CPU_SETSIZE)
				return -1;
			p = e;
		}
		for (long c = a; c <= b; c++)
			CPU_SET((int)c, set);
		if (*p == ',' && p[1])
			p++;
		else if (*p)
			return -1;
	}
	return 0;
}

int rd_parse_long(const char *v, long lo, long hi, long *out)
{
	char *e;
	errno = 0;
	long l = strtol(v, &e, 10);
	if (!*v || *e || errno || l < lo || l > hi)
		return -1;
	*out = l;
	return 0;
}

int rd_parse_double(const char *v, double lo, double hi, double *out)
{
	char *e;
	errno = 0;
	double d = strtod(v, &e);
	if (!*v || *e || errno || !isfinite(d) || d < lo || d > hi)
		return -1;
	*out = d;
	return 0;
}

int rd_parse_solver(const char *v)
{
	return !strcmp(v, "fast") ? 0 : !strcmp(v, "paper") ? 1 : -1;
}

int rd_split_hostport(const char *s, char *host, size_t hcap, char *port, size_t pcap,
		      rt_err *err)
{
	const char *colon;
	host[0] = 0;
	if (s[0] == '[') {
		const char *close = strchr(s, ']');
		if (!close || close[1] != ':' || !close[2])
			return rt_err_set(err, RT_ERR_PARSE, "'%s' is not [ADDRESS]:PORT", s);
		if ((size_t)(close - s - 1) >= hcap)
			return rt_err_set(err, RT_ERR_PARSE, "'%s': address too long", s);
		memcpy(host, s + 1, (size_t)(close - s - 1));
		host[close - s - 1] = 0;
		colon = close + 1;
	} else if ((colon = strrchr(s, ':'))) {
		if ((size_t)(colon - s) >= hcap)
			return rt_err_set(err, RT_ERR_PARSE, "'%s': host too long", s);
		memcpy(host, s, (size_t)(colon - s));
		host[colon - s] = 0;
	} else {
		colon = s - 1; /* just a port */
	}
	long pn;
	if (rd_parse_long(colon + 1, 1, 65535, &pn))
		return rt_err_set(err, RT_ERR_PARSE, "'%s': port is not a number in 1..65535", s);
	snprintf(port, pcap, "%ld", pn);
	return 0;
}
