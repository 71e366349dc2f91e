/* retargetd: logging to stderr.
 *
 * One line per message. Under systemd (JOURNAL_STREAM set, the way
 * systemd tells a service its stderr goes to the journal) each line starts
 * with the sd-daemon.h priority prefix "<N>", which journald turns into
 * the entry's priority; otherwise lines read "retargetd: warning: ...".
 *
 * Bad input is logged through a rate limiter (rd_ratelimit): a flood of
 * garbage must not turn into a flood of log lines, which would cost more
 * than dropping the garbage.
 */
#ifndef RD_LOG_H
#define RD_LOG_H

#include <stdint.h>

/* syslog priorities, as journald reads them */
typedef enum rd_level {
	RD_LOG_ERR = 3,
	RD_LOG_WARNING = 4,
	RD_LOG_NOTICE = 5,
	RD_LOG_INFO = 6,
	RD_LOG_DEBUG = 7,
} rd_level;

/* Decide the prefix style (reads JOURNAL_STREAM) and the threshold. */
void rd_log_init(rd_level threshold);
void rd_log_set_level(rd_level threshold);
/* "err", "warning", "notice", "info", "debug" (also "error", "warn");
 * -1 if unknown. */
int rd_log_parse_level(const char *s);
const char *rd_log_level_name(rd_level l);

void rd_log(rd_level l, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

/* At most `burst` lines per `interval_ns`; the rest are counted and
 * reported ("N similar messages suppressed") with the next line let
 * through. Zero-initialise, then set burst and interval_ns. */
typedef struct rd_ratelimit {
	int64_t interval_ns;
	int burst;
	int64_t window_start;
	int used;
	long suppressed;
} rd_ratelimit;

#define RD_RATELIMIT_INIT(burst_, interval_ms_)                                                    \
	{ .interval_ns = (int64_t)(interval_ms_) * 1000000, .burst = (burst_) }

/* Log through rl: the same as rd_log when the limiter lets it through. */
void rd_log_rl(rd_ratelimit *rl, rd_level l, const char *fmt, ...)
	__attribute__((format(printf, 3, 4)));

#endif
