/* retargetd: the UDP protocol's input adapter (rd_in_udp.c). The daemon
 * reaches it through the table of inputs (rd_input.c) only; this header is
 * for the tests that drive the daemon by hand. */
#ifndef RD_IN_UDP_H
#define RD_IN_UDP_H

#include "rd_host.h"

struct rd_udp;

/* Read what the UDP socket holds now, as the loop does when it is
 * readable. */
void rd_in_udp_drain(rd_daemon *d);
/* The socket's state and counters (rd_udp.h). */
struct rd_udp *rd_in_udp_socket(rd_daemon *d);

#endif
