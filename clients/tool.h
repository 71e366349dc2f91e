/* What the command-line tools (retarget, retarget-send, retarget-sub)
 * share: the program name in messages, the bad-usage message and exit
 * status, whole-string number parsing, --help / --version, and the
 * SIGINT / SIGTERM stop flag. */
#ifndef RT_TOOL_H
#define RT_TOOL_H

#include <signal.h>

/* Exit status of bad input: a bad option, file or number. */
#define EXIT_BADINPUT 2

/* The name messages start with ("retarget-send"); set once, first. */
void tool_set_name(const char *name);
const char *tool_name(void);

/* "NAME: " fmt (with a as its one %s) "\nTry 'NAME --help'." on stderr;
 * returns EXIT_BADINPUT. */
int tool_bad(const char *fmt, const char *a);

/* After getopt_long (opterr = 0, optstring starting with ':'): the message
 * for ':' (missing argument) or anything else (unknown option). */
int tool_bad_option(int c, char **argv);

/* --help: usage on stdout, exit 0. --version: "NAME (retargetd) VERSION",
 * exit 0. */
_Noreturn void tool_help(const char *usage);
_Noreturn void tool_version(const char *version);

/* The whole of s as a number, or -1 (nothing written on failure):
 * a decimal int in 0..INT_MAX; a decimal long >= min; a finite double;
 * an unsigned 64-bit integer in base (as strtoull; no sign). */
int tool_parse_int(const char *s, int *v);
int tool_parse_long(const char *s, long min, long *v);
int tool_parse_double(const char *s, double *v);
int tool_parse_u64(const char *s, int base, unsigned long long *v);

/* Set by SIGINT and SIGTERM once tool_catch_stop() has run. */
extern volatile sig_atomic_t tool_stop;
void tool_catch_stop(void);

#endif
