/* retargetd: the UDP socket (rd_udp.h).
 *
 * The socket is made large (SO_RCVBUF, SO_SNDBUF): what no user-space
 * process can prevent is the kernel dropping datagrams when a flood fills
 * the socket buffer faster than it is drained. Every datagram carries its
 * kernel receive time (SO_TIMESTAMPNS): the 5 ms budget starts when the
 * kernel had it, not when the daemon got round to reading it.
 */
#include "rd_udp.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <systemd/sd-daemon.h>

#include "rt_solver.h" /* rt_now_ns */

#define RCVBUF_BYTES (4 << 20)
#define SNDBUF_BYTES (4 << 20)

const char *rd_addr_str(const struct sockaddr_storage *a, socklen_t alen, char *buf, size_t cap)
{
	char h[INET6_ADDRSTRLEN];
	(void)alen;
	if (a->ss_family == AF_INET6) {
		const struct sockaddr_in6 *s = (const struct sockaddr_in6 *)a;
		inet_ntop(AF_INET6, &s->sin6_addr, h, sizeof h);
		snprintf(buf, cap, "[%s]:%u", h, ntohs(s->sin6_port));
	} else if (a->ss_family == AF_INET) {
		const struct sockaddr_in *s = (const struct sockaddr_in *)a;
		inet_ntop(AF_INET, &s->sin_addr, h, sizeof h);
		snprintf(buf, cap, "%s:%u", h, ntohs(s->sin_port));
	} else {
		snprintf(buf, cap, "(unknown)");
	}
	return buf;
}

void rd_addr_key(const struct sockaddr_storage *a, unsigned char k[19])
{
	memset(k, 0, 19);
	k[0] = (unsigned char)a->ss_family;
	if (a->ss_family == AF_INET6) {
		const struct sockaddr_in6 *s = (const struct sockaddr_in6 *)a;
		memcpy(k + 1, &s->sin6_port, 2);
		memcpy(k + 3, &s->sin6_addr, 16);
	} else if (a->ss_family == AF_INET) {
		const struct sockaddr_in *s = (const struct sockaddr_in *)a;
		memcpy(k + 1, &s->sin_port, 2);
		memcpy(k + 3, &s->sin_addr, 4);
	}
}

int rd_addr_eq(const struct sockaddr_storage *a, socklen_t al, const struct sockaddr_storage *b,
	       socklen_t bl)
{
	(void)al;
	(void)bl;
	unsigned char ka[19], kb[19];
	rd_addr_key(a, ka);
	rd_addr_key(b, kb);
	return !memcmp(ka, kb, sizeof ka);
}

static void tune(int fd)
{
	int one = 1, rb = RCVBUF_BYTES, sb = SNDBUF_BYTES;
	setsockopt(fd, SOL_SOCKET, SO_TIMESTAMPNS, &one, sizeof one);
	/* as root, past net.core.rmem_max; otherwise as large as allowed */
	if (setsockopt(fd, SOL_SOCKET, SO_RCVBUFFORCE, &rb, sizeof rb))
		setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rb, sizeof rb);
	if (setsockopt(fd, SOL_SOCKET, SO_SNDBUFFORCE, &sb, sizeof sb))
		setsockopt(fd, SOL_SOCKET, SO_SNDBUF, &sb, sizeof sb);
}

/* Socket activation (retargetd.socket, systemd-socket-activate): take the
 * first datagram socket systemd handed over (SD_LISTEN_FDS_START...),
 * close the others. Returns 1 if one was taken, 0 if none was handed,
 * negative on error. */
static int take_activated(rd_udp *u, rt_err *err)
{
	int n = sd_listen_fds(1);
	if (n < 0)
		return rt_err_set(err, RT_ERR_IO, "sd_listen_fds: %s", strerror(-n));
	int fd = -1;
	for (int i = 0; i < n; i++) {
		int f = SD_LISTEN_FDS_START + i;
		if (fd < 0 && sd_is_socket(f, AF_UNSPEC, SOCK_DGRAM, -1) > 0) {
			fd = f;
			continue;
		}
		rd_log(RD_LOG_WARNING, "socket activation: ignoring descriptor %d (not a datagram "
				       "socket, or not the first)", f);
		close(f);
	}
	if (n > 0 && fd < 0)
		return rt_err_set(err, RT_ERR_IO,
				  "socket activation: %d descriptors handed, none a datagram socket", n);
	if (fd < 0)
		return 0;
	int fl = fcntl(fd, F_GETFL);
	if (fl < 0 || fcntl(fd, F_SETFL, fl | O_NONBLOCK) || fcntl(fd, F_SETFD, FD_CLOEXEC))
		return rt_err_set(err, RT_ERR_IO, "socket activation: fcntl: %s", strerror(errno));
	tune(fd);
	struct sockaddr_storage ss;
	socklen_t sl = sizeof ss;
	getsockname(fd, (struct sockaddr *)&ss, &sl);
	rd_addr_str(&ss, sl, u->listen_name, sizeof u->listen_name);
	u->fd = fd;
	u->activated = 1;
	rd_log(RD_LOG_INFO, "socket activation: UDP %s from systemd (listen setting not used)",
	       u->listen_name);
	return 1;
}

static int udp_open(rd_udp *u, const rd_config *cfg, rt_err *err)
{
	int act = take_activated(u, err);
	if (act < 0)
		return act;
	if (act)
		return 0;
	char host[256], port[16];
	if (rd_split_hostport(cfg->listen, host, sizeof host, port, sizeof port, err))
		return RT_ERR_PARSE;
	struct addrinfo hints, *res = NULL;
	memset(&hints, 0, sizeof hints);
	hints.ai_family = AF_UNSPEC;
	hints.ai_socktype = SOCK_DGRAM;
	hints.ai_flags = AI_PASSIVE | AI_NUMERICSERV;
	int gai = getaddrinfo(host[0] ? host : "127.0.0.1", port, &hints, &res);
	if (gai)
		return rt_err_set(err, RT_ERR_IO, "--listen %s: %s", cfg->listen, gai_strerror(gai));
	int fd = socket(res->ai_family, SOCK_DGRAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
	if (fd < 0) {
		freeaddrinfo(res);
		return rt_err_set(err, RT_ERR_IO, "socket: %s", strerror(errno));
	}
	tune(fd);
	if (bind(fd, res->ai_addr, res->ai_addrlen)) {
		int e = errno;
		close(fd);
		freeaddrinfo(res);
		return rt_err_set(err, RT_ERR_IO, "bind %s: %s", cfg->listen, strerror(e));
	}
	freeaddrinfo(res);
	struct sockaddr_storage ss;
	socklen_t sl = sizeof ss;
	getsockname(fd, (struct sockaddr *)&ss, &sl);
	rd_addr_str(&ss, sl, u->listen_name, sizeof u->listen_name);
	u->fd = fd;
	return 0;
}

/* ------------------------------------------------------------ sending */

void rd_udp_flush(rd_udp *d)
{
	int off = 0;
	while (off < d->nsend) {
		int n = sendmmsg(d->fd, d->smsg + off, (unsigned)(d->nsend - off), 0);
		if (n < 0) {
			if (errno == EINTR)
				continue;
			/* the first datagram failed (buffer full, or an ICMP
			 * error queued for a vanished subscriber): count it
			 * and go on with the others */
			if (d->sent_err[off])
				(*d->sent_err[off])++;
			d->send_errors++;
			off++;
			continue;
		}
		for (int i = off; i < off + n; i++)
			if (d->sent_ok[i])
				(*d->sent_ok[i])++;
		d->datagrams_out += (uint64_t)n;
		off += n;
	}
	d->nsend = 0;
}

void rd_udp_queue(rd_udp *d, const struct sockaddr_storage *addr, socklen_t alen,
		  const uint8_t *buf, size_t len, uint64_t *ok, uint64_t *err)
{
	if (d->nsend == RD_BATCH)
		rd_udp_flush(d);
	int i = d->nsend++;
	d->siov[i].iov_base = (void *)buf;
	d->siov[i].iov_len = len;
	memset(&d->smsg[i], 0, sizeof d->smsg[i]);
	d->smsg[i].msg_hdr.msg_name = (void *)addr;
	d->smsg[i].msg_hdr.msg_namelen = alen;
	d->smsg[i].msg_hdr.msg_iov = &d->siov[i];
	d->smsg[i].msg_hdr.msg_iovlen = 1;
	d->sent_ok[i] = ok;
	d->sent_err[i] = err;
}

size_t rd_udp_reply(rd_udp *d, const struct sockaddr_storage *addr, socklen_t alen,
		    const rtw_packet *p, size_t max_len)
{
	uint8_t buf[RTW_MAX_DATAGRAM];
	size_t n = rtw_encode(p, buf, sizeof buf);
	if (!n || (max_len && n > max_len))
		return 0;
	if (sendto(d->fd, buf, n, 0, (const struct sockaddr *)addr, alen) != (ssize_t)n) {
		d->send_errors++;
		return 0;
	}
	d->datagrams_out++;
	return n;
}

/* ------------------------------------------------------------ the one */

static int udp_make(rd_daemon *d, void **out, rt_err *err)
{
	rd_udp *u = calloc(1, sizeof *u);
	if (!u)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	u->d = d;
	u->fd = -1;
	rd_hist_reset(&u->batch_hist);
	int rc = rd_cookie_init(&u->jar, d->start_ns / 1000000000, err);
	if (!rc)
		rc = udp_open(u, &d->cfg, err);
	if (rc) {
		if (u->fd >= 0)
			close(u->fd);
		free(u);
		return rc;
	}
	*out = u;
	return 0;
}

static void udp_release(void *p)
{
	rd_udp *u = p;
	if (u->fd >= 0)
		close(u->fd);
	free(u);
}

int rd_udp_get(rd_daemon *d, rd_udp **out, rt_err *err)
{
	void *p = NULL;
	int rc = rd_host_shared(d, "udp", udp_make, udp_release, &p, err);
	*out = p;
	return rc;
}

const char *rd_bad_name(int r)
{
	if (r < RTW_REJ_COUNT_)
		return rtw_reject_name((rtw_reject)r);
	switch (r) {
	case RD_BAD_RATE: return "rate_limited";
	case RD_BAD_UNANNOUNCED: return "unannounced";
	case RD_BAD_ANNOUNCE: return "bad_announce";
	case RD_BAD_STREAMS_FULL: return "streams_full";
	case RD_BAD_UNEXPECTED: return "unexpected";
	case RD_BAD_SUBSCRIBE: return "subscribe_refused";
	}
	return "?";
}
