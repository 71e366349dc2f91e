#include "rd_log.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "rt_solver.h" /* rt_now_ns */

static int journal;
static rd_level threshold = RD_LOG_INFO;

void rd_log_init(rd_level t)
{
	/* systemd sets JOURNAL_STREAM to "device:inode" of the stream it
	 * connected; a prefix on a terminal would only be noise */
	const char *js = getenv("JOURNAL_STREAM");
	journal = js && *js;
	threshold = t;
}

void rd_log_set_level(rd_level t) { threshold = t; }

int rd_log_parse_level(const char *s)
{
	static const struct {
		const char *name;
		rd_level l;
	} names[] = {
		{"err", RD_LOG_ERR},	     {"error", RD_LOG_ERR},	{"warning", RD_LOG_WARNING},
		{"warn", RD_LOG_WARNING}, {"notice", RD_LOG_NOTICE}, {"info", RD_LOG_INFO},
		{"debug", RD_LOG_DEBUG},
	};
	for (size_t i = 0; i < sizeof names / sizeof names[0]; i++)
		if (!strcasecmp(s, names[i].name))
			return (int)names[i].l;
	return -1;
}

const char *rd_log_level_name(rd_level l)
{
	switch (l) {
	case RD_LOG_ERR: return "error";
	case RD_LOG_WARNING: return "warning";
	case RD_LOG_NOTICE: return "notice";
	case RD_LOG_INFO: return "info";
	case RD_LOG_DEBUG: return "debug";
	}
	return "info";
}

static void vlog(rd_level l, long suppressed, const char *fmt, va_list ap)
{
	/* one buffer, one write: lines from a daemon under load must not
	 * interleave half-way with anything else on stderr */
	char line[1024];
	int n;
	if (journal)
		n = snprintf(line, sizeof line, "<%d>", (int)l);
	else if (l <= RD_LOG_WARNING)
		n = snprintf(line, sizeof line, "retargetd: %s: ", rd_log_level_name(l));
	else
		n = snprintf(line, sizeof line, "retargetd: ");
	if (n < 0)
		n = 0;
	int m = vsnprintf(line + n, sizeof line - (size_t)n, fmt, ap);
	if (m > 0)
		n = n + m < (int)sizeof line ? n + m : (int)sizeof line - 1;
	if (suppressed > 0 && n < (int)sizeof line - 1) {
		m = snprintf(line + n, sizeof line - (size_t)n, " (%ld similar messages suppressed)",
			     suppressed);
		if (m > 0)
			n = n + m < (int)sizeof line ? n + m : (int)sizeof line - 1;
	}
	if (n > (int)sizeof line - 2)
		n = (int)sizeof line - 2;
	line[n++] = '\n';
	fwrite(line, 1, (size_t)n, stderr);
}

void rd_log(rd_level l, const char *fmt, ...)
{
	if (l > threshold)
		return;
	va_list ap;
	va_start(ap, fmt);
	vlog(l, 0, fmt, ap);
	va_end(ap);
}

void rd_log_rl(rd_ratelimit *rl, rd_level l, const char *fmt, ...)
{
	if (l > threshold)
		return;
	int64_t now = rt_now_ns();
	if (now - rl->window_start >= rl->interval_ns) {
		rl->window_start = now;
		rl->used = 0;
	}
	if (rl->used >= rl->burst) {
		rl->suppressed++;
		return;
	}
	rl->used++;
	long s = rl->suppressed;
	rl->suppressed = 0;
	va_list ap;
	va_start(ap, fmt);
	vlog(l, s, fmt, ap);
	va_end(ap);
}
