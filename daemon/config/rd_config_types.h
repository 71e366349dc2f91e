/* retargetd: the configuration as data (rd_config.h reads it; the
 * settings table, rd_settings.c, names its fields). */
#ifndef RD_CONFIG_TYPES_H
#define RD_CONFIG_TYPES_H

#include "rd_devcfg.h"

#define RD_PATH_LEN     1024
#define RD_NAME_LEN     64 /* profile and stream names (RTW_MAX_NAME + 1) */
#define RD_MAX_PROFILES 32
#define RD_MAX_RULES    256 /* [stream NAME] sections */
#define RD_MAX_SCALES   32  /* per profile */
#define RD_SCALE_LEN    160
#define RD_MAX_SETTINGS 32 /* rows of rd_settings.c */

#define RD_DEFAULT_CONFIG  "/etc/retargetd/retargetd.conf"
#define RD_DEFAULT_LISTEN  "127.0.0.1:7650"
#define RD_DEFAULT_CONTROL "/run/retargetd/control"
#define RD_DEFAULT_PROFILE "default"
#define RD_DEFAULT_VMC     "127.0.0.1:39539" /* the VMC protocol's port */
#define RD_MAX_VMC_OUT     8                 /* [vmc-out NAME] sections */

typedef struct rd_profile_def {
	char name[RD_NAME_LEN];
	char target[RD_PATH_LEN]; /* "" : the sender's own skeleton */
	char map[RD_PATH_LEN];    /* "" : joints matched by name */
	int nscales;
	char scales[RD_MAX_SCALES][RD_SCALE_LEN]; /* "NAME=F" */
} rd_profile_def;

typedef struct rd_stream_rule {
	char stream[RD_NAME_LEN];
	char profile[RD_NAME_LEN];
} rd_stream_rule;

/* [vmc-out NAME]: a Marionette the poses go to over the VMC protocol. */
typedef struct rd_vmc_out_def {
	char name[RD_NAME_LEN];
	char to[256];               /* HOST:PORT; RD_DEFAULT_VMC */
	char profile[RD_NAME_LEN];  /* only streams of that profile; "": all */
	char stream[RD_NAME_LEN];   /* only that stream; "": all */
} rd_vmc_out_def;

typedef struct rd_config {
	char listen[256]; /* HOST:PORT, [V6]:PORT */
	char control[RD_PATH_LEN];
	int max_subscribers;
	int max_streams;
	int subscriber_timeout_ms;
	int stream_timeout_ms;
	double budget_ms;
	double hold_ms;         /* distance streams: a pair missing keeps its value this long */
	int solver_paper;       /* 1: the paper's exact solver (rt_retarget_opts_paper) */
	int log_level;          /* rd_level */
	int source_rate;        /* datagrams per second a source may send... */
	int source_burst;       /* ...and in a burst, before it is dropped */
	int busy_poll_us;       /* spin this long after an event before sleeping */
	char cpu_affinity[256]; /* CPU list "0,2-3"; "": not pinned */
	int sched_fifo;         /* SCHED_FIFO priority 1..99; 0: SCHED_OTHER */
	int mlockall;           /* 1: mlockall(MCL_CURRENT | MCL_FUTURE) */
	int nprofiles;          /* profiles[0] is always "default" */
	rd_profile_def profiles[RD_MAX_PROFILES];
	int nrules;
	rd_stream_rule rules[RD_MAX_RULES];
	rd_devices_cfg devices; /* [devices], [device NAME] */
	char vmc_out[256];      /* --vmc-out HOST:PORT: every stream; "": none */
	int nvmc_out;
	rd_vmc_out_def vmc_outs[RD_MAX_VMC_OUT];
} rd_config;

/* Overrides from the command line: the profile options, and the value
 * given for each setting of rd_settings.h (NULL: not given), applied as
 * the [daemon] key would be, after the file. */
typedef struct rd_cli {
	const char *config; /* NULL: RD_DEFAULT_CONFIG, missing is fine */
	const char *target;
	const char *map;
	int nscales;
	const char *scales[RD_MAX_SCALES];
	const char *set[RD_MAX_SETTINGS]; /* by rd_setting_id (rd_settings.h) */
} rd_cli;

#endif
