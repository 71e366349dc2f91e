/* retargetd: the control socket (a UNIX stream socket, for retargetctl)
 * and the report it serves. The report is the daemon's own lines, the
 * streams', and each input's and publisher's part (their report members):
 * a new adapter brings its part with it. */
#ifndef RD_CONTROL_H
#define RD_CONTROL_H

#include <stdint.h>

#include "rd_host.h"

int rd_control_open(rd_daemon *d, rt_err *err);
void rd_control_close(rd_daemon *d);
void rd_control_tick(rd_daemon *d, int64_t now);
/* The status report ("status") or the flat counters ("counters"), into a
 * malloc'd string (control path only). */
char *rd_status_text(rd_daemon *d, int counters);

#endif
