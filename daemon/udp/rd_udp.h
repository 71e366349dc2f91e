/* retargetd: the UDP socket of the wire protocol (proto/PROTOCOL.md),
 * shared by its input adapter (inputs/rd_in_udp.c: announcements, frames,
 * distances) and its publisher (outputs/rd_out_udp.c: subscriptions,
 * poses): one socket, one port, as the protocol has it.
 *
 * This part owns the socket (bound from [daemon] listen, or handed over by
 * systemd), the batched send queue, one-off replies, the address helpers
 * and the counters of datagrams. Neither side includes the other: the
 * publisher registers what it does with the datagrams that are its
 * business (rd_udp_subscriber_hooks), the input delivers them.
 */
#ifndef RD_UDP_H
#define RD_UDP_H

#include <netinet/in.h>
#include <stdint.h>
#include <sys/socket.h>

#include "rd_cookie.h"
#include "rd_hist.h"
#include "rd_host.h"
#include "rt_wire.h"

#define RD_BATCH    64   /* datagrams per recvmmsg / sendmmsg */
#define RD_RECV_BUF 2048 /* > RTW_MAX_DATAGRAM: oversize is detected */

/* Why a datagram was dropped before (or without) reaching a stream; the
 * first RTW_REJ_COUNT_ are rtw_decode's reasons. */
typedef enum rd_bad {
	RD_BAD_RATE = RTW_REJ_COUNT_, /* its source is over its token bucket */
	RD_BAD_UNANNOUNCED,           /* a frame of a stream not announced (yet) */
	RD_BAD_ANNOUNCE,              /* an announcement that does not add up */
	RD_BAD_STREAMS_FULL,          /* a new stream past max_streams (d->streams_full) */
	RD_BAD_UNEXPECTED,            /* a message the daemon only sends */
	RD_BAD_SUBSCRIBE,             /* a Subscribe or Unsubscribe that was refused */
	RD_BAD_COUNT_
} rd_bad;

const char *rd_bad_name(int r);

/* What the publisher does with the datagrams that are its business. */
typedef struct rd_udp_subscriber_hooks {
	void *ctx;
	void (*subscribe)(void *ctx, const rtw_packet *p, const struct sockaddr_storage *from,
	                  socklen_t flen, size_t dlen);
	void (*unsubscribe)(void *ctx, const rtw_packet *p, const struct sockaddr_storage *from,
	                    socklen_t flen);
	/* a datagram from `from` failed validation (reason: rd_bad) */
	void (*bad)(void *ctx, const struct sockaddr_storage *from, socklen_t flen, int reason);
} rd_udp_subscriber_hooks;

typedef struct rd_udp {
	rd_daemon *d;
	int fd;
	int activated;         /* the socket came from sd_listen_fds */
	char listen_name[300]; /* as bound, for logs and status */
	rd_cookie_jar jar;
	rd_udp_subscriber_hooks subs; /* ctx NULL: no publisher */

	/* counters */
	uint64_t datagrams_in, batches, bad[RD_BAD_COUNT_];
	uint64_t cookies_sent, cookies_bad, announce_requests, datagrams_out, send_errors;
	rd_hist batch_hist; /* datagrams per receive batch */

	/* send batch; each datagram's counter (a subscriber's, or NULL) */
	int nsend;
	struct mmsghdr smsg[RD_BATCH];
	struct iovec siov[RD_BATCH];
	uint64_t *sent_ok[RD_BATCH], *sent_err[RD_BATCH];
} rd_udp;

/* The daemon's one UDP socket: opened (bound to [daemon] listen, or taken
 * from systemd's socket activation) by the first caller, the same for the
 * others; closed when the daemon stops. 0 and *out, or a negative
 * rt_status with err (RT_ERR_PARSE: a bad listen address). */
int rd_udp_get(rd_daemon *d, rd_udp **out, rt_err *err);

/* Queue one datagram to addr (flushed when the queue is full and by
 * rd_udp_flush); ok / err, if not NULL, count it as sent or failed. */
void rd_udp_queue(rd_udp *u, const struct sockaddr_storage *addr, socklen_t alen,
                  const uint8_t *buf, size_t len, uint64_t *ok, uint64_t *err);
void rd_udp_flush(rd_udp *u);
/* Encode p and send it now (replies: cookies, errors, requests). Returns
 * the length sent, 0 if it did not fit or failed. max_len: do not send if
 * the encoding is longer (no amplification), 0 for no limit. */
size_t rd_udp_reply(rd_udp *u, const struct sockaddr_storage *addr, socklen_t alen,
                    const rtw_packet *p, size_t max_len);

/* Address as "HOST:PORT" (IPv6 as [HOST]:PORT). */
const char *rd_addr_str(const struct sockaddr_storage *a, socklen_t alen, char *buf, size_t cap);
int rd_addr_eq(const struct sockaddr_storage *a, socklen_t al, const struct sockaddr_storage *b,
               socklen_t bl);
/* family, port, address: a fixed-layout key with no sockaddr padding */
void rd_addr_key(const struct sockaddr_storage *a, unsigned char k[19]);

#endif
