/* retargetd: every tunable, declared once.
 *
 * One row per setting (libsurvive's STATIC_CONFIG_ITEM is the model): its
 * [daemon] key, its command-line flag, type and range, default, the
 * --help line and the man page's paragraph. The embedded defaults
 * (rd_config_defaults), the [daemon] section reader, the command-line
 * parser, `retargetd --help` and the option lists of retargetd(8) and
 * retargetd.conf(5) (between their "settings: begin/end" markers, checked
 * by the man_settings test, rewritten by `rd-settings-doc --update`) all
 * come from this table, so they cannot drift apart; the same test checks
 * that systemd/retargetd.conf.example shows every [daemon] key with this
 * table's default.
 *
 * Adding a setting: a field in rd_config (rd_config.h), an id below and a
 * row in rd_settings.c; then `build/daemon/rd-settings-doc --update docs/man`.
 */
#ifndef RD_SETTINGS_H
#define RD_SETTINGS_H

#include <stddef.h>
#include <stdio.h>

typedef enum rd_setting_id {
	/* command line only (handled by retargetd.c) */
	RD_S_CONFIG,
	RD_S_LISTEN,
	RD_S_CONTROL,
	RD_S_TARGET,
	RD_S_MAP,
	RD_S_SCALE,
	RD_S_BUDGET_MS,
	RD_S_HOLD_MS,
	RD_S_MAX_SUBSCRIBERS,
	RD_S_MAX_STREAMS,
	RD_S_SUBSCRIBER_TIMEOUT_MS,
	RD_S_STREAM_TIMEOUT_MS,
	RD_S_SOURCE_RATE,
	RD_S_SOURCE_BURST,
	RD_S_SOLVER,
	RD_S_PAPER,
	RD_S_LOG_LEVEL,
	RD_S_BUSY_POLL_US,
	RD_S_CPU_AFFINITY,
	RD_S_SCHED_FIFO,
	RD_S_MLOCKALL,
	RD_S_VMC_OUT,
	RD_S_HELP,
	RD_S_VERSION,
	RD_S_COUNT_
} rd_setting_id;

typedef enum rd_setting_type {
	RD_T_CLI = 0, /* a command-line option with its own handling (no rd_config field) */
	RD_T_STRING,  /* char[size]; nonempty if lo > 0 */
	RD_T_INT,     /* int in lo..hi */
	RD_T_DOUBLE,  /* double in lo..hi */
	RD_T_BOOL,    /* int 0/1: yes|no|true|false|1|0 (a flag without argument) */
	RD_T_SOLVER,  /* int: fast 0, paper 1 */
	RD_T_LEVEL,   /* int rd_level: error .. debug */
	RD_T_CPUS,    /* char[size]: a CPU list, "" for none */
} rd_setting_type;

typedef struct rd_setting {
	const char *key;     /* [daemon] key; NULL: command line only */
	const char *flag;    /* long option without "--"; NULL: config file only */
	char shortopt;       /* 0: none */
	const char *metavar; /* the argument's name; NULL: the option takes none */
	rd_setting_type type;
	double lo, hi;
	const char *def;     /* the default, as written in the file; NULL: none */
	size_t offset, size; /* the rd_config field (RD_T_CLI: unused) */
	const char *group;   /* --help heading the option is listed under ("" : none) */
	const char *help;    /* one line (or two) for --help */
	const char *doc;     /* the man pages' paragraph (roff text); NULL: help */
} rd_setting;

extern const rd_setting rd_settings[RD_S_COUNT_];

struct rd_config;

/* Parse v as setting id into c. 0, or -1 with "'V' is not ..." in msg. */
int rd_setting_apply(struct rd_config *c, int id, const char *v, char *msg, size_t cap);
/* The id whose [daemon] key is key, or -1. */
int rd_setting_by_key(const char *key);
/* Every row's default into c (the rows with a key and a default). */
void rd_settings_defaults(struct rd_config *c);

/* `retargetd --help`'s option list, wrapped to 79 columns. */
void rd_settings_help(FILE *f);
/* The man page fragments: section 8 (OPTIONS) or 5 ([daemon] keys). */
void rd_settings_man(FILE *f, int section);

#endif
