/* retargetd: the UDP socket.
 *
 * Receive: recvmmsg, RD_BATCH datagrams at a time, each with its kernel
 * receive timestamp (SO_TIMESTAMPNS, wall clock, converted to
 * CLOCK_MONOTONIC once per batch): the 5 ms budget starts when the kernel
 * had the datagram, not when the daemon got round to reading it.
 *
 * Fairness: every source address has a token bucket (source_rate
 * datagrams per second, source_burst deep). A datagram from a source over
 * its bucket is dropped before it is decoded, so a flood from one socket
 * costs a few hundred nanoseconds a datagram and cannot crowd out the
 * decoding, solving and publishing of other senders' streams; the
 * one-slot mailbox per stream bounds the solves a flooding *valid* stream
 * can cause to one per batch. What no user-space process can prevent is
 * the kernel dropping datagrams when a flood fills the socket buffer
 * faster than it is drained, so the buffer is made large (SO_RCVBUF).
 */
#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <stdio.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include <systemd/sd-daemon.h>

#include "rd_daemon.h"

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

/* family, port, address: a fixed-layout key with no sockaddr padding */
static void addr_key(const struct sockaddr_storage *a, unsigned char k[19])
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
	addr_key(a, ka);
	addr_key(b, kb);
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

static void batch_init(rd_daemon *d)
{
	for (int i = 0; i < RD_BATCH; i++) {
		d->riov[i].iov_base = d->rbuf[i];
		d->riov[i].iov_len = RD_RECV_BUF;
	}
}

/* Socket activation (retargetd.socket, systemd-socket-activate): take the
 * first datagram socket systemd handed over (SD_LISTEN_FDS_START...),
 * close the others. Returns 1 if one was taken, 0 if none was handed,
 * negative on error. */
static int take_activated(rd_daemon *d, rt_err *err)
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
	rd_addr_str(&ss, sl, d->listen_name, sizeof d->listen_name);
	d->udp_fd = fd;
	d->activated = 1;
	rd_log(RD_LOG_INFO, "socket activation: UDP %s from systemd (listen setting not used)",
	       d->listen_name);
	batch_init(d);
	return 1;
}

int rd_net_open(rd_daemon *d, rt_err *err)
{
	int act = take_activated(d, err);
	if (act < 0)
		return act;
	if (act)
		return 0;
	char host[256], port[16];
	if (rd_split_hostport(d->cfg.listen, host, sizeof host, port, sizeof port, err))
		return RT_ERR_PARSE;
	struct addrinfo hints, *res = NULL;
	memset(&hints, 0, sizeof hints);
	hints.ai_family = AF_UNSPEC;
	hints.ai_socktype = SOCK_DGRAM;
	hints.ai_flags = AI_PASSIVE | AI_NUMERICSERV;
	int gai = getaddrinfo(host[0] ? host : "127.0.0.1", port, &hints, &res);
	if (gai)
		return rt_err_set(err, RT_ERR_IO, "--listen %s: %s", d->cfg.listen, gai_strerror(gai));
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
		return rt_err_set(err, RT_ERR_IO, "bind %s: %s", d->cfg.listen, strerror(e));
	}
	freeaddrinfo(res);
	struct sockaddr_storage ss;
	socklen_t sl = sizeof ss;
	getsockname(fd, (struct sockaddr *)&ss, &sl);
	rd_addr_str(&ss, sl, d->listen_name, sizeof d->listen_name);
	d->udp_fd = fd;
	batch_init(d);
	return 0;
}

/* ------------------------------------------------------------ sending */

void rd_net_flush(rd_daemon *d)
{
	int off = 0;
	while (off < d->nsend) {
		int n = sendmmsg(d->udp_fd, d->smsg + off, (unsigned)(d->nsend - off), 0);
		if (n < 0) {
			if (errno == EINTR)
				continue;
			/* the first datagram failed (buffer full, or an ICMP
			 * error queued for a vanished subscriber): count it
			 * and go on with the others */
			if (d->ssub[off])
				d->ssub[off]->send_errors++;
			d->send_errors++;
			off++;
			continue;
		}
		for (int i = off; i < off + n; i++)
			if (d->ssub[i]) {
				d->ssub[i]->datagrams++;
			}
		d->datagrams_out += (uint64_t)n;
		off += n;
	}
	d->nsend = 0;
}

void rd_net_queue(rd_daemon *d, const struct sockaddr_storage *addr, socklen_t alen,
		  const uint8_t *buf, size_t len, rd_sub *sub)
{
	if (d->nsend == RD_BATCH)
		rd_net_flush(d);
	int i = d->nsend++;
	d->siov[i].iov_base = (void *)buf;
	d->siov[i].iov_len = len;
	memset(&d->smsg[i], 0, sizeof d->smsg[i]);
	d->smsg[i].msg_hdr.msg_name = (void *)addr;
	d->smsg[i].msg_hdr.msg_namelen = alen;
	d->smsg[i].msg_hdr.msg_iov = &d->siov[i];
	d->smsg[i].msg_hdr.msg_iovlen = 1;
	d->ssub[i] = sub;
}

size_t rd_net_reply(rd_daemon *d, const struct sockaddr_storage *addr, socklen_t alen,
		    const rtw_packet *p, size_t max_len)
{
	uint8_t buf[RTW_MAX_DATAGRAM];
	size_t n = rtw_encode(p, buf, sizeof buf);
	if (!n || (max_len && n > max_len))
		return 0;
	if (sendto(d->udp_fd, buf, n, 0, (const struct sockaddr *)addr, alen) != (ssize_t)n) {
		d->send_errors++;
		return 0;
	}
	d->datagrams_out++;
	return n;
}

/* ---------------------------------------------------------- receiving */

static uint32_t key_hash(const unsigned char k[19])
{
	uint32_t h = 2166136261u;
	for (int i = 0; i < 19; i++) {
		h ^= k[i];
		h *= 16777619u;
	}
	return h;
}

/* Take a token from the source's bucket; 0 if it has none. The table is
 * open-addressed over a short probe window; a new source evicts the
 * window's least recently seen entry (a spoofing flood can only evict
 * buckets, which a real sender then gets back full: never worse than
 * no limit). */
static int source_admit(rd_daemon *d, const struct sockaddr_storage *a, int64_t now)
{
	unsigned char k[19];
	addr_key(a, k);
	uint32_t h = key_hash(k);
	rd_source *victim = NULL, *s = NULL;
	for (int i = 0; i < 8; i++) {
		rd_source *e = &d->sources[(h + (uint32_t)i) & (RD_SOURCES - 1)];
		if (e->used && !memcmp(e->key, k, sizeof k)) {
			s = e;
			break;
		}
		if (!victim || !e->used || (victim->used && e->last_ns < victim->last_ns))
			victim = e;
	}
	const double rate = d->cfg.source_rate, burst = d->cfg.source_burst;
	if (!s) {
		s = victim;
		s->used = 1;
		memcpy(s->key, k, sizeof k);
		s->tokens = burst;
		s->last_ns = now;
	}
	/* receive times come from kernel stamps and may step back a little
	 * between batches: no negative refill */
	if (now > s->last_ns) {
		double t = s->tokens + rate * (double)(now - s->last_ns) * 1e-9;
		s->tokens = t > burst ? burst : t;
		s->last_ns = now;
	}
	if (s->tokens < 1)
		return 0;
	s->tokens -= 1;
	return 1;
}

static int64_t rx_time(const struct msghdr *m, int64_t mono_now, int64_t real_now)
{
	for (struct cmsghdr *c = CMSG_FIRSTHDR(m); c; c = CMSG_NXTHDR((struct msghdr *)m, c))
		if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS) {
			struct timespec ts;
			memcpy(&ts, CMSG_DATA(c), sizeof ts);
			int64_t real = (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
			int64_t age = real_now - real;
			/* a wall clock stepped under us: no better than now */
			if (age < 0 || age > 10 * 1000000000LL)
				return mono_now;
			return mono_now - age;
		}
	return mono_now;
}

static void bad(rd_daemon *d, int reason, const struct sockaddr_storage *from, socklen_t fl)
{
	char a[80];
	d->bad[reason]++;
	rd_log_rl(&d->rl_bad, RD_LOG_WARNING, "dropped a datagram from %s: %s",
		  rd_addr_str(from, fl, a, sizeof a), rd_bad_name(reason));
	if (reason < RTW_REJ_COUNT_)
		rd_sub_on_bad(d, from, fl, reason);
}

static void dispatch(rd_daemon *d, const uint8_t *buf, size_t len, int truncated,
		     const struct sockaddr_storage *from, socklen_t fl, int64_t rx_ns)
{
	if (!source_admit(d, from, rx_ns)) {
		d->bad[RD_BAD_RATE]++; /* no log line: that is the point */
		return;
	}
	if (truncated) {
		bad(d, RTW_REJ_SIZE, from, fl);
		return;
	}
	rtw_packet *p = NULL;
	rtw_reject r = rtw_decode(&d->arena, buf, len, &p);
	if (r != RTW_OK) {
		bad(d, (int)r, from, fl);
		return;
	}
	switch (p->body_case) {
	case RETARGETD__V1__PACKET__BODY_FRAME:
		rd_stream_on_frame(d, p, from, fl, rx_ns, len);
		break;
	case RETARGETD__V1__PACKET__BODY_DISTANCES:
		rd_stream_on_distances(d, p, from, fl, rx_ns, len);
		break;
	case RETARGETD__V1__PACKET__BODY_ANNOUNCE:
		rd_stream_on_announce(d, p, from, fl, rx_ns, len);
		break;
	case RETARGETD__V1__PACKET__BODY_SUBSCRIBE:
		rd_sub_on_subscribe(d, p, from, fl, len);
		break;
	case RETARGETD__V1__PACKET__BODY_UNSUBSCRIBE:
		rd_sub_on_unsubscribe(d, p, from, fl);
		break;
	default:
		bad(d, RD_BAD_UNEXPECTED, from, fl);
		break;
	}
}

/* One recvmmsg batch; returns the datagrams read (0: the socket is empty). */
static int receive_batch(rd_daemon *d, int fd)
{
	for (int i = 0; i < RD_BATCH; i++) {
		struct msghdr *m = &d->rmsg[i].msg_hdr;
		m->msg_name = &d->raddr[i];
		m->msg_namelen = sizeof d->raddr[i];
		m->msg_iov = &d->riov[i];
		m->msg_iovlen = 1;
		m->msg_control = d->rcmsg[i];
		m->msg_controllen = sizeof d->rcmsg[i];
		m->msg_flags = 0;
	}
	int n = recvmmsg(fd, d->rmsg, RD_BATCH, MSG_DONTWAIT, NULL);
	if (n <= 0)
		return 0; /* EAGAIN, or an ICMP error of an earlier send */
	/* the wall clock first, then the monotonic one: a preemption between
	 * the two reads can only make a receive time later, never earlier than
	 * the datagram's arrival */
	struct timespec rt;
	clock_gettime(CLOCK_REALTIME, &rt);
	int64_t mono = rt_now_ns();
	int64_t real = (int64_t)rt.tv_sec * 1000000000 + rt.tv_nsec;
	d->batches++;
	rd_hist_add(&d->batch_hist, n);
	for (int i = 0; i < n; i++) {
		struct msghdr *m = &d->rmsg[i].msg_hdr;
		size_t len = d->rmsg[i].msg_len;
		int trunc = (m->msg_flags & MSG_TRUNC) || len > RTW_MAX_DATAGRAM;
		d->datagrams_in++;
		dispatch(d, d->rbuf[i], len, trunc, &d->raddr[i], m->msg_namelen,
			 rx_time(m, mono, real));
	}
	rd_net_flush(d);
	return n;
}

/* Drain the socket before anything is solved: when the daemon falls
 * behind, what waits in the kernel's socket buffer is a FIFO queue that
 * nothing bounds but its size (seconds of frames), while what waits in a
 * stream's mailbox is one frame. So read everything there is (up to
 * RD_DRAIN_BATCHES batches, which bounds the time a flood can keep the
 * solver waiting) and let the mailboxes keep the newest frame of each
 * stream; the older ones count as overrun. */
#define RD_DRAIN_BATCHES 32

void rd_net_on_udp(void *ctx, int fd, uint32_t events)
{
	rd_daemon *d = ctx;
	(void)events;
	for (int k = 0; k < RD_DRAIN_BATCHES; k++)
		if (receive_batch(d, fd) < RD_BATCH)
			break;
}
