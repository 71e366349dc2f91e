/* retargetd: the value parsers every setting uses (numbers, the solver's
 * name, CPU lists, addresses): one of each, for the command line, the
 * [daemon] keys and the [device] sections alike.
 */
#ifndef RD_PARSE_H
#define RD_PARSE_H

#include <stddef.h>

#include "rt_error.h"

/* A whole string as a decimal integer / a finite number in [lo, hi]
 * (nothing before or after it): 0 and *out set, or -1 and *out untouched. */
int rd_parse_long(const char *v, long lo, long hi, long *out);
int rd_parse_double(const char *v, double lo, double hi, double *out);
/* "fast" 0, "paper" 1 (rd_config.solver_paper), anything else -1. */
int rd_parse_solver(const char *v);

/* Parse a CPU list "0,2-3" into a cpu_set_t; -1 if malformed. */
int rd_parse_cpus(const char *s, void *cpu_set);

/* Parse "HOST:PORT" / "[V6]:PORT" / ":PORT" / "PORT" into host and port
 * strings for getaddrinfo (host "" means the default 127.0.0.1). */
int rd_split_hostport(const char *s, char *host, size_t hcap, char *port, size_t pcap,
		      rt_err *err);

#endif
