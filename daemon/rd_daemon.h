/* retargetd: the daemon — start, run, reload, stop (rd_daemon.c), over
 * the shared state of rd_host.h. The pipeline: input adapters
 * (inputs/rd_input.h, listed in inputs/rd_input.c) feed streams
 * (streams/rd_stream.h), which solve and hand each pose to the publishers
 * (outputs/rd_output.h, listed in outputs/rd_output.c). ARCHITECTURE.md
 * walks through it.
 *
 * This header gathers the module headers for the programs and the tests;
 * no module includes it (so none depends on all the others).
 */
#ifndef RD_DAEMON_H
#define RD_DAEMON_H

#include "rd_control.h"
#include "rd_host.h"
#include "rd_input.h"
#include "rd_output.h"
#include "rd_stream.h"

int rd_daemon_init(rd_daemon *d, const rd_cli *cli, rt_err *err);
int rd_daemon_run(rd_daemon *d);
void rd_daemon_free(rd_daemon *d);
/* Re-read the config file and apply it (SIGHUP, retargetctl reload).
 * Returns 0, or non-zero with err saying why the new configuration was
 * refused (the old one is kept; STATUS= says so until a reload succeeds).
 * err may be NULL. */
int rd_daemon_reload(rd_daemon *d, rt_err *err);
/* Apply the real-time knobs of the configuration (cpu_affinity,
 * sched_fifo, mlockall; all off by default); returns the number that could
 * not be had, each logged: the daemon runs on without them. */
int rd_daemon_realtime(rd_daemon *d);

#endif
