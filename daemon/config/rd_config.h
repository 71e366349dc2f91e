/* retargetd: configuration — embedded defaults, an INI file (rd_ini.h) and
 * command-line overrides, in that order.
 *
 *   [daemon]          listen, control, max_subscribers, max_streams,
 *                     subscriber_timeout_ms, stream_timeout_ms, budget_ms,
 *                     hold_ms, solver (fast | paper),
 *                     log_level, source_rate, source_burst, busy_poll_us,
 *                     cpu_affinity, sched_fifo, mlockall (real-time knobs,
 *                     applied at start only)
 *   [profile NAME]    target (BVH; absent: the sender's own skeleton), map,
 *                     scale (space-separated NAME=F list, applied in order)
 *   [stream NAME]     profile = NAME
 *   [devices], [device NAME]  sensor devices (rd_devcfg.h)
 *
 * The profile called "default" is what every stream without a [stream]
 * section gets; without one it is the sender's own skeleton, unscaled.
 * Everything is checked when read (unknown sections and keys, numbers out
 * of range, streams naming a profile that does not exist), so a typo is an
 * error at start or on SIGHUP, never a silently ignored setting.
 */
#ifndef RD_CONFIG_H
#define RD_CONFIG_H

#include "rd_config_types.h"
#include "rd_parse.h"
#include "rt_error.h"

void rd_cli_init(rd_cli *c);

/* The embedded defaults. */
void rd_config_defaults(rd_config *c);

/* Defaults, then the config file, then the command line. A missing
 * default config file is fine (embedded defaults); a missing file named
 * with --config is an error. On error c is unspecified. */
int rd_config_build(rd_config *c, const rd_cli *cli, rt_err *err);

/* The profile a stream gets (never NULL: falls back to "default"). */
const rd_profile_def *rd_config_profile_for(const rd_config *c, const char *stream);
const rd_profile_def *rd_config_find_profile(const rd_config *c, const char *name);

#endif
