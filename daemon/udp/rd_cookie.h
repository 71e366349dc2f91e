/* retargetd: stateless subscriber cookies.
 *
 * A cookie is SipHash-2-4, keyed with a random secret, of the subscriber's
 * address, port and a time bucket. The daemon answers a Subscribe from an
 * address it has not verified with the cookie and keeps nothing: an echo
 * is checked by recomputing it. So a spoofed source address gets one
 * packet no larger than the request (no amplification) and costs the
 * daemon no memory, however many addresses are spoofed.
 *
 * A cookie stays valid for the bucket it was made in and the next one
 * (RD_COOKIE_BUCKET_S each); the secret is replaced every
 * RD_COOKIE_ROTATE_S and the previous one is still accepted for one
 * rotation, so a live subscriber never sees its cookie refused between two
 * heartbeats, while a cookie leaked or sniffed long ago stops working.
 */
#ifndef RD_COOKIE_H
#define RD_COOKIE_H

#include <stdint.h>
#include <sys/socket.h>

#include "rt_error.h"

#define RD_COOKIE_BUCKET_S 60
#define RD_COOKIE_ROTATE_S 600

typedef struct rd_cookie_jar {
	uint64_t key[2][2]; /* [0] current secret, [1] previous */
	int64_t rotated_s;  /* when key[0] was made (monotonic seconds) */
} rd_cookie_jar;

/* Draw the first secret (getrandom). */
int rd_cookie_init(rd_cookie_jar *j, int64_t now_s, rt_err *err);
/* Rotate the secret if it is due; call from the housekeeping timer. */
void rd_cookie_tick(rd_cookie_jar *j, int64_t now_s);
/* The cookie for addr now (never 0: 0 means "no cookie" on the wire). */
uint64_t rd_cookie_make(const rd_cookie_jar *j, const struct sockaddr *addr,
			socklen_t alen, int64_t now_s);
/* 1 if c is a cookie this jar made for addr and it has not expired. */
int rd_cookie_check(const rd_cookie_jar *j, const struct sockaddr *addr, socklen_t alen,
		    int64_t now_s, uint64_t c);

/* SipHash-2-4 of len bytes under the 128-bit key k. */
uint64_t rd_siphash(const uint64_t k[2], const void *data, size_t len);

#endif
