/* libretarget-client: senders and subscribers of the retargetd protocol
 * (proto/PROTOCOL.md), on top of the shared wire helpers (rt_wire.h).
 */
#include "rtc.h"

#include <errno.h>
#include <math.h>
#include <netdb.h>
#include <poll.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/random.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "rt_wire.h"

#define NS_PER_MS 1000000LL
#define ANNOUNCE_INTERVAL_S 2.0	 /* periodic re-announcement */
#define REQUEST_GAP_NS (100 * NS_PER_MS) /* answer requests at most this often */
#define RETRY_MS 1000		 /* Subscribe again while no cookie came */
#define RESEND_GAP_NS (1000 * NS_PER_MS) /* resend_targets at most this often */
#define REFUSED_BACKOFF_MS 5000	 /* after TOO_MANY_SUBSCRIBERS */
#define REFUSED_RETRY_MS 200	 /* Subscribe again after "port unreachable" */
#define RCVBUF_BYTES (1 << 20)

_Static_assert(RTC_MAX_JOINTS == RTW_MAX_JOINTS && RTC_MAX_ANCHORS == RTW_MAX_ANCHORS &&
                   RTC_ANCHOR_NODE(0) == RTW_ANCHOR_NODE &&
                   RTC_MAX_DIST_PAIRS == RTW_MAX_DIST_PAIRS,
               "rtc.h limits are the protocol's (rt_wire.h)");

/* ------------------------------------------------------------ common */

static int seterr(rtc_err *err, int code, const char *fmt, ...)
	__attribute__((format(printf, 3, 4)));

static int seterr(rtc_err *err, int code, const char *fmt, ...)
{
	if (err) {
		va_list ap;
		va_start(ap, fmt);
		vsnprintf(err->msg, sizeof err->msg, fmt, ap);
		va_end(ap);
	}
	return code;
}

const char *rtc_status_name(int code)
{
	switch (code) {
	case RTC_OK: return "RTC_OK";
	case RTC_ERR_INVALID: return "RTC_ERR_INVALID";
	case RTC_ERR_RESOLVE: return "RTC_ERR_RESOLVE";
	case RTC_ERR_SOCKET: return "RTC_ERR_SOCKET";
	case RTC_ERR_SEND: return "RTC_ERR_SEND";
	case RTC_ERR_RECV: return "RTC_ERR_RECV";
	case RTC_ERR_LIMIT: return "RTC_ERR_LIMIT";
	case RTC_ERR_NOMEM: return "RTC_ERR_NOMEM";
	}
	return "RTC_ERR_UNKNOWN";
}

int64_t rtc_now_ns(void)
{
	struct timespec ts;

	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000000000LL + ts.tv_nsec;
}

static const struct {
	const char *name, *alias;
	double metres;
} units_tab[] = {
	[RTC_UNITS_METRES] = {"m", "metres", 1.0},
	[RTC_UNITS_CENTIMETRES] = {"cm", "centimetres", 0.01},
	[RTC_UNITS_MILLIMETRES] = {"mm", "millimetres", 0.001},
	[RTC_UNITS_INCHES] = {"in", "inches", 0.0254},
	[RTC_UNITS_CMU] = {"cmu", "cmu", 0.0254 / 0.45},
};
#define NUNITS ((int)(sizeof units_tab / sizeof units_tab[0]))

double rtc_units_metres(rtc_units u)
{
	return (int)u >= 0 && (int)u < NUNITS ? units_tab[u].metres : 0;
}

const char *rtc_units_name(rtc_units u)
{
	return (int)u >= 0 && (int)u < NUNITS ? units_tab[u].name : NULL;
}

int rtc_units_parse(const char *s, rtc_units *u)
{
	for (int i = 0; s && i < NUNITS; i++)
		if (!strcmp(s, units_tab[i].name) || !strcmp(s, units_tab[i].alias)) {
			*u = (rtc_units)i;
			return 0;
		}
	if (s && (!strcmp(s, "meters") || !strcmp(s, "centimeters") || !strcmp(s, "millimeters"))) {
		*u = s[0] == 'm' && s[1] == 'e' ? RTC_UNITS_METRES
		     : s[0] == 'c'		? RTC_UNITS_CENTIMETRES
						: RTC_UNITS_MILLIMETRES;
		return 0;
	}
	return -1;
}

static int parse_port(const char *s, int *port)
{
	char *e;
	long v;

	errno = 0;
	v = strtol(s, &e, 10);
	if (!*s || *e || errno || v < 1 || v > 65535)
		return -1;
	*port = (int)v;
	return 0;
}

int rtc_parse_hostport(const char *s, char *host, size_t hostlen, int *port, rtc_err *err)
{
	const char *colon, *h = s, *p = NULL;
	size_t hl;

	if (!s || !*s)
		return seterr(err, RTC_ERR_INVALID, "empty address");
	if (s[0] == '[') {
		const char *close = strchr(s, ']');
		if (!close || (close[1] && close[1] != ':'))
			return seterr(err, RTC_ERR_INVALID, "'%s': expected [ADDRESS]:PORT", s);
		h = s + 1;
		hl = (size_t)(close - h);
		if (close[1] == ':')
			p = close + 2;
	} else if ((colon = strchr(s, ':')) && !strchr(colon + 1, ':')) {
		hl = (size_t)(colon - s);
		p = colon + 1;
	} else if (!colon && strspn(s, "0123456789") == strlen(s)) {
		hl = 0;
		p = s;
	} else {
		hl = strlen(s); /* a host name, or a bare IPv6 address */
	}
	if (p && parse_port(p, port))
		return seterr(err, RTC_ERR_INVALID, "'%s': port '%s' is not a number in 1..65535", s,
			      p);
	if (hl) {
		if (hl >= hostlen)
			return seterr(err, RTC_ERR_INVALID, "'%s': host name too long", s);
		memcpy(host, h, hl);
		host[hl] = 0;
	}
	return 0;
}

/* A UDP socket connected to host:port (the kernel then delivers only the
 * daemon's datagrams). */
static int open_socket(const char *host, int port, int rcvbuf, int *fd_out, rtc_err *err)
{
	struct addrinfo hints, *res = NULL, *ai;
	char ps[16];
	int rc, fd = -1, e = 0;

	if (!host || !*host)
		host = RTC_DEFAULT_HOST;
	if (port == 0)
		port = RTC_DEFAULT_PORT;
	if (port < 1 || port > 65535)
		return seterr(err, RTC_ERR_INVALID, "port %d is not in 1..65535", port);
	memset(&hints, 0, sizeof hints);
	hints.ai_family = AF_UNSPEC;
	hints.ai_socktype = SOCK_DGRAM;
	hints.ai_flags = AI_NUMERICSERV;
	snprintf(ps, sizeof ps, "%d", port);
	rc = getaddrinfo(host, ps, &hints, &res);
	if (rc)
		return seterr(err, RTC_ERR_RESOLVE, "cannot resolve '%s': %s", host,
			      gai_strerror(rc));
	for (ai = res; ai; ai = ai->ai_next) {
		fd = socket(ai->ai_family, ai->ai_socktype | SOCK_CLOEXEC, ai->ai_protocol);
		if (fd < 0) {
			e = errno;
			continue;
		}
		if (connect(fd, ai->ai_addr, ai->ai_addrlen) == 0)
			break;
		e = errno;
		close(fd);
		fd = -1;
	}
	freeaddrinfo(res);
	if (fd < 0)
		return seterr(err, RTC_ERR_SOCKET, "cannot open a UDP socket to %s:%d: %s", host,
			      port, strerror(e));
	if (rcvbuf > 0)
		setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);
	*fd_out = fd;
	return 0;
}

/* Send one datagram. A pending "connection refused" (ICMP port
 * unreachable from an earlier datagram: nobody listens yet) is reported by
 * the kernel instead of sending, so it is counted and the send retried. */
static int send_dgram(int fd, const uint8_t *d, size_t len, uint64_t *refused)
{
	int tries = 0;

	for (;;) {
		ssize_t n = send(fd, d, len, 0);
		if (n == (ssize_t)len)
			return 0;
		if (n < 0 && errno == EINTR)
			continue;
		if (n < 0 && errno == ECONNREFUSED) {
			(*refused)++;
			if (++tries < 3)
				continue;
			return 0;
		}
		return -1;
	}
}

/* Up to three distinct letters of XYZ. */
static int order_valid(const char *s)
{
	int seen = 0;
	size_t n = s ? strnlen(s, 4) : 4;

	if (n > 3)
		return 0;
	for (size_t i = 0; i < n; i++) {
		int bit = s[i] == 'X' ? 1 : s[i] == 'Y' ? 2 : s[i] == 'Z' ? 4 : 0;
		if (!bit || (seen & bit))
			return 0;
		seen |= bit;
	}
	return 1;
}

static uint64_t random_session(const void *salt)
{
	uint64_t v = 0;

	if (getrandom(&v, sizeof v, GRND_NONBLOCK) != (ssize_t)sizeof v) {
		/* splitmix64 of the clock, the pid and an address */
		v = (uint64_t)rtc_now_ns() ^ ((uint64_t)getpid() << 32) ^ (uint64_t)(uintptr_t)salt;
		v += 0x9e3779b97f4a7c15ull;
		v = (v ^ (v >> 30)) * 0xbf58476d1ce4e5b9ull;
		v = (v ^ (v >> 27)) * 0x94d049bb133111ebull;
		v ^= v >> 31;
	}
	return v ? v : 1;
}

/* ================================================================ sender */

struct rtc_sender {
	int fd;
	char stream[RTC_MAX_NAME + 1];
	uint64_t session, next_seq;
	uint32_t hash;
	int njoints;
	int units, up;
	float frame_time;
	int has_layout;
	char names[RTC_MAX_JOINTS][RTC_MAX_NAME + 1];
	Retargetd__V1__Joint joints[RTC_MAX_JOINTS];
	Retargetd__V1__Joint *jp[RTC_MAX_JOINTS];
	char orders[RTC_MAX_JOINTS][4];
	char *orderp[RTC_MAX_JOINTS];
	protobuf_c_boolean haspos[RTC_MAX_JOINTS];
	float pos[RTC_MAX_JOINTS * 3];
	int nanchors;
	float anchors[RTC_MAX_ANCHORS * 3];
	/* a distance frame being sent */
	uint32_t node_a[RTC_MAX_DIST_PAIRS], node_b[RTC_MAX_DIST_PAIRS];
	float dist[RTC_MAX_DIST_PAIRS], conf[RTC_MAX_DIST_PAIRS];
	double interval;
	int64_t next_announce_ns, last_answer_ns;
	rtc_sender_stats stats;
	rtw_arena arena;
};

typedef struct emit_ctx {
	int fd;
	uint64_t *refused, *datagrams;
	int err; /* errno of a failed send */
} emit_ctx;

static int emit_send(void *ctx, const uint8_t *d, size_t len)
{
	emit_ctx *c = ctx;

	if (send_dgram(c->fd, d, len, c->refused)) {
		c->err = errno;
		return 1;
	}
	(*c->datagrams)++;
	return 0;
}

static int split_send(int fd, const rtw_packet *pk, uint64_t *refused, uint64_t *datagrams,
		      const char *what, rtc_err *err)
{
	emit_ctx c = {fd, refused, datagrams, 0};
	int rc = rtw_split(pk, emit_send, &c);

	if (rc == 0)
		return 0;
	if (c.err)
		return seterr(err, RTC_ERR_SEND, "sending %s: %s", what, strerror(c.err));
	return seterr(err, RTC_ERR_LIMIT, "%s does not fit the protocol's datagrams", what);
}

static int validate_skeleton(const char *stream, const rtc_skeleton *sk, rtc_err *err)
{
	if (!stream || !rtw_name_valid(stream))
		return seterr(err, RTC_ERR_INVALID,
			      "stream name '%s' is not 1..%d bytes without control characters",
			      stream ? stream : "(null)", RTC_MAX_NAME);
	if (!sk || !sk->names || !sk->parents || !sk->offsets)
		return seterr(err, RTC_ERR_INVALID, "skeleton without names, parents or offsets");
	if (sk->njoints < 1 || sk->njoints > RTC_MAX_JOINTS)
		return seterr(err, RTC_ERR_LIMIT, "skeleton has %d joints (1..%d allowed)",
			      sk->njoints, RTC_MAX_JOINTS);
	if (!rtc_units_name(sk->units))
		return seterr(err, RTC_ERR_INVALID, "unknown units %d", (int)sk->units);
	if (sk->up != RTC_UP_Y && sk->up != RTC_UP_Z)
		return seterr(err, RTC_ERR_INVALID, "unknown up axis %d", (int)sk->up);
	if (!isfinite(sk->frame_time) || sk->frame_time < 0)
		return seterr(err, RTC_ERR_INVALID, "frame time %g is not a number >= 0",
			      sk->frame_time);
	if (!sk->rotation_order != !sk->has_position)
		return seterr(err, RTC_ERR_INVALID,
			      "give both rotation_order and has_position, or neither");
	for (int j = 0; j < sk->njoints; j++) {
		const char *nm = sk->names[j];
		if (!nm || !rtw_name_valid(nm))
			return seterr(err, strlen(nm ? nm : "") > RTC_MAX_NAME ? RTC_ERR_LIMIT
									   : RTC_ERR_INVALID,
				      "joint %d: name '%.80s' is not 1..%d bytes without control "
				      "characters",
				      j, nm ? nm : "(null)", RTC_MAX_NAME);
		for (int k = 0; k < j; k++)
			if (!strcmp(sk->names[k], nm))
				return seterr(err, RTC_ERR_INVALID,
					      "joints %d and %d are both named '%s'", k, j, nm);
		int p = sk->parents[j];
		if (j == 0 && p != -1)
			return seterr(err, RTC_ERR_INVALID,
				      "joint 0 (%s): the root's parent must be -1, not %d", nm, p);
		if (j > 0 && (p < 0 || p >= j))
			return seterr(err, RTC_ERR_INVALID,
				      "joint %d (%s): parent %d is not a joint before it", j, nm, p);
		for (int k = 0; k < 3; k++)
			if (!isfinite(sk->offsets[j][k]))
				return seterr(err, RTC_ERR_INVALID, "joint %d (%s): offset not finite",
					      j, nm);
		if (sk->rotation_order && !order_valid(sk->rotation_order[j]))
			return seterr(err, RTC_ERR_INVALID,
				      "joint %d (%s): rotation order '%s' is not up to 3 distinct "
				      "letters of XYZ",
				      j, nm, sk->rotation_order[j] ? sk->rotation_order[j] : "(null)");
	}
	return 0;
}

static int sender_announce(rtc_sender *s, rtc_err *err)
{
	rtw_packet pk;
	Retargetd__V1__Announce an = RETARGETD__V1__ANNOUNCE__INIT;
	int rc;

	rtw_packet_init(&pk);
	an.stream = s->stream;
	an.session = s->session;
	an.units = (Retargetd__V1__Units)s->units;
	an.up = (Retargetd__V1__UpAxis)s->up;
	an.njoints = (uint32_t)s->njoints;
	an.n_joints = (size_t)s->njoints;
	an.joints = s->jp;
	an.skeleton_hash = s->hash;
	an.frame_time = s->frame_time;
	if (s->has_layout) {
		an.n_rotation_order = (size_t)s->njoints;
		an.rotation_order = s->orderp;
		an.n_has_position = (size_t)s->njoints;
		an.has_position = s->haspos;
	}
	an.n_anchors = 3 * (size_t)s->nanchors;
	an.anchors = s->anchors;
	pk.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE;
	pk.announce = &an;
	rc = split_send(s->fd, &pk, &s->stats.refused, &s->stats.datagrams, "announcement", err);
	if (rc)
		return rc;
	s->stats.announces++;
	s->next_announce_ns = rtc_now_ns() + (int64_t)(s->interval * 1e9);
	return 0;
}

int rtc_sender_open(rtc_sender **out, const char *host, int port, const char *stream,
		    const rtc_skeleton *sk, rtc_err *err)
{
	rtc_sender *s;
	int rc, n;
	const char *names[RTC_MAX_JOINTS];
	int parents[RTC_MAX_JOINTS];

	*out = NULL;
	if ((rc = validate_skeleton(stream, sk, err)))
		return rc;
	s = calloc(1, sizeof *s);
	if (!s)
		return seterr(err, RTC_ERR_NOMEM, "out of memory");
	if ((rc = open_socket(host, port, 0, &s->fd, err))) {
		free(s);
		return rc;
	}
	n = sk->njoints;
	snprintf(s->stream, sizeof s->stream, "%s", stream);
	s->njoints = n;
	s->units = (int)sk->units;
	s->up = (int)sk->up;
	s->frame_time = (float)sk->frame_time;
	s->has_layout = sk->rotation_order != NULL;
	s->interval = ANNOUNCE_INTERVAL_S;
	for (int j = 0; j < n; j++) {
		snprintf(s->names[j], sizeof s->names[j], "%s", sk->names[j]);
		retargetd__v1__joint__init(&s->joints[j]);
		s->joints[j].name = s->names[j];
		s->joints[j].parent = sk->parents[j];
		s->joints[j].ox = sk->offsets[j][0];
		s->joints[j].oy = sk->offsets[j][1];
		s->joints[j].oz = sk->offsets[j][2];
		s->jp[j] = &s->joints[j];
		if (s->has_layout) {
			snprintf(s->orders[j], sizeof s->orders[j], "%s", sk->rotation_order[j]);
			s->haspos[j] = sk->has_position[j] != 0;
		}
		s->orderp[j] = s->orders[j];
		names[j] = s->names[j];
		parents[j] = sk->parents[j];
	}
	s->hash = rtw_skeleton_hash(n, names, parents, sk->offsets);
	s->session = random_session(s);
	if ((rc = sender_announce(s, err))) {
		rtc_sender_close(s);
		return rc;
	}
	*out = s;
	return 0;
}

void rtc_sender_close(rtc_sender *s)
{
	if (!s)
		return;
	if (s->fd >= 0)
		close(s->fd);
	free(s);
}

int rtc_sender_fd(const rtc_sender *s) { return s->fd; }
uint64_t rtc_sender_session(const rtc_sender *s) { return s->session; }
uint32_t rtc_sender_skeleton_hash(const rtc_sender *s) { return s->hash; }
int rtc_sender_njoints(const rtc_sender *s) { return s->njoints; }
uint64_t rtc_sender_next_sequence(const rtc_sender *s) { return s->next_seq; }

void rtc_sender_set_announce_interval(rtc_sender *s, double seconds)
{
	s->interval = isfinite(seconds) && seconds > 0 ? seconds : 0;
	s->next_announce_ns = rtc_now_ns() + (int64_t)(s->interval * 1e9);
}

int rtc_sender_announce(rtc_sender *s, rtc_err *err) { return sender_announce(s, err); }

void rtc_sender_get_stats(const rtc_sender *s, rtc_sender_stats *st) { *st = s->stats; }

/* Handle what the daemon sent (AnnounceRequests) and a due announcement.
 * Returns the number of requests answered. */
static int sender_service(rtc_sender *s, rtc_err *err)
{
	uint8_t buf[RTW_MAX_DATAGRAM + 1];
	int answered = 0, rc;

	for (;;) {
		ssize_t n = recv(s->fd, buf, sizeof buf, MSG_DONTWAIT | MSG_TRUNC);
		rtw_packet *p;
		if (n < 0) {
			if (errno == EINTR)
				continue;
			if (errno == EAGAIN || errno == EWOULDBLOCK)
				break;
			if (errno == ECONNREFUSED) {
				s->stats.refused++;
				continue;
			}
			return seterr(err, RTC_ERR_RECV, "receiving: %s", strerror(errno));
		}
		if ((size_t)n > RTW_MAX_DATAGRAM ||
		    rtw_decode(&s->arena, buf, (size_t)n, &p) != RTW_OK ||
		    p->body_case != RETARGETD__V1__PACKET__BODY_ANNOUNCE_REQUEST ||
		    strcmp(p->announce_request->stream, s->stream)) {
			s->stats.dropped++;
			continue;
		}
		s->stats.announce_requests++;
		int64_t now = rtc_now_ns();
		if (s->last_answer_ns && now - s->last_answer_ns < REQUEST_GAP_NS)
			continue;
		if ((rc = sender_announce(s, err)))
			return rc;
		s->last_answer_ns = now;
		answered++;
	}
	if (s->interval > 0 && rtc_now_ns() >= s->next_announce_ns &&
	    (rc = sender_announce(s, err)))
		return rc;
	return answered;
}

int rtc_sender_poll(rtc_sender *s, int timeout_ms, rtc_err *err)
{
	if (timeout_ms != 0) {
		struct pollfd pfd = {s->fd, POLLIN, 0};
		int wait = timeout_ms;
		if (s->interval > 0) {
			int64_t due = (s->next_announce_ns - rtc_now_ns()) / NS_PER_MS + 1;
			if (due < 0)
				due = 0;
			if (wait < 0 || due < wait)
				wait = (int)due;
		}
		if (poll(&pfd, 1, wait) < 0 && errno != EINTR)
			return seterr(err, RTC_ERR_RECV, "poll: %s", strerror(errno));
	}
	return sender_service(s, err);
}

int rtc_sender_new_session(rtc_sender *s, rtc_err *err)
{
	uint64_t old = s->session;

	do
		s->session = random_session(s);
	while (s->session == old);
	s->next_seq = 0;
	return sender_announce(s, err);
}

int rtc_sender_send(rtc_sender *s, const float (*pos)[3], int64_t capture_ns, rtc_err *err)
{
	rtw_packet pk;
	Retargetd__V1__Frame fr = RETARGETD__V1__FRAME__INIT;
	int rc;

	for (int j = 0; j < s->njoints; j++)
		for (int k = 0; k < 3; k++)
			if (!isfinite(pos[j][k]))
				return seterr(err, RTC_ERR_INVALID,
					      "frame %llu: joint %d (%s): position not finite",
					      (unsigned long long)s->next_seq, j, s->names[j]);
	if ((rc = sender_service(s, err)) < 0)
		return rc;
	memcpy(s->pos, pos, sizeof(float) * 3 * (size_t)s->njoints);
	rtw_packet_init(&pk);
	fr.stream = s->stream;
	fr.session = s->session;
	fr.sequence = s->next_seq;
	fr.capture_ns = capture_ns == RTC_NOW ? rtc_now_ns() : capture_ns;
	fr.njoints = (uint32_t)s->njoints;
	fr.n_positions = 3 * (size_t)s->njoints;
	fr.positions = s->pos;
	fr.skeleton_hash = s->hash;
	pk.body_case = RETARGETD__V1__PACKET__BODY_FRAME;
	pk.frame = &fr;
	if ((rc = split_send(s->fd, &pk, &s->stats.refused, &s->stats.datagrams, "frame", err)))
		return rc;
	s->next_seq++;
	s->stats.frames++;
	return 0;
}

int rtc_sender_set_anchors(rtc_sender *s, int n, const float (*xyz)[3], rtc_err *err)
{
	if (n < 0 || n > RTC_MAX_ANCHORS || (n && !xyz))
		return seterr(err, n > RTC_MAX_ANCHORS ? RTC_ERR_LIMIT : RTC_ERR_INVALID,
		              "%d anchors (0..%d)", n, RTC_MAX_ANCHORS);
	for (int k = 0; k < n; k++)
		for (int i = 0; i < 3; i++)
			if (!isfinite(xyz[k][i]))
				return seterr(err, RTC_ERR_INVALID, "anchor %d: not finite", k);
	for (int k = 0; k < n; k++)
		for (int i = 0; i < 3; i++)
			s->anchors[3 * k + i] = xyz[k][i];
	s->nanchors = n;
	return sender_announce(s, err);
}

int rtc_sender_send_distances(rtc_sender *s, const rtc_distance *m, int n, int64_t capture_ns,
                              rtc_err *err)
{
	rtw_packet pk;
	Retargetd__V1__DistanceFrame fr = RETARGETD__V1__DISTANCE_FRAME__INIT;
	int rc;

	if (n < 0 || n > RTC_MAX_DIST_PAIRS || (n && !m))
		return seterr(err, n < 0 || (n && !m) ? RTC_ERR_INVALID : RTC_ERR_LIMIT,
		              "frame %llu: %d distances (0..%d)", (unsigned long long)s->next_seq,
		              n, RTC_MAX_DIST_PAIRS);
	for (int i = 0; i < n; i++) {
		const rtc_distance *e = &m[i];
		unsigned nj = (unsigned)s->njoints;
		int b_ok = e->b < nj ||
		           (e->b >= RTC_ANCHOR_NODE(0) && e->b < RTC_ANCHOR_NODE(s->nanchors));
		if (e->a >= nj || !b_ok || e->a == e->b)
			return seterr(
			    err, RTC_ERR_INVALID,
			    "frame %llu: distance %d: nodes %u-%u (%d joints, %d anchors)",
			    (unsigned long long)s->next_seq, i, e->a, e->b, s->njoints,
			    s->nanchors);
		if (!isfinite(e->d) || e->d < 0 || !(e->confidence >= 0 && e->confidence <= 1))
			return seterr(err, RTC_ERR_INVALID,
			              "frame %llu: distance %d (%u-%u): %g, confidence %g: not a "
			              "distance >= 0 with a confidence in [0, 1]",
			              (unsigned long long)s->next_seq, i, e->a, e->b, e->d,
			              e->confidence);
		s->node_a[i] = e->a;
		s->node_b[i] = e->b;
		s->dist[i] = e->d;
		s->conf[i] = e->confidence;
	}
	if ((rc = sender_service(s, err)) < 0)
		return rc;
	rtw_packet_init(&pk);
	fr.stream = s->stream;
	fr.session = s->session;
	fr.sequence = s->next_seq;
	fr.capture_ns = capture_ns == RTC_NOW ? rtc_now_ns() : capture_ns;
	fr.skeleton_hash = s->hash;
	fr.n_node_a = fr.n_node_b = fr.n_distance = fr.n_confidence = (size_t)n;
	fr.node_a = s->node_a;
	fr.node_b = s->node_b;
	fr.distance = s->dist;
	fr.confidence = s->conf;
	pk.body_case = RETARGETD__V1__PACKET__BODY_DISTANCES;
	pk.distances = &fr;
	if ((rc = split_send(s->fd, &pk, &s->stats.refused, &s->stats.datagrams, "distance frame",
	                     err)))
		return rc;
	s->next_seq++;
	s->stats.frames++;
	return 0;
}

/* ============================================================ subscriber */

typedef struct sub_stream {
	char name[RTC_MAX_NAME + 1];
	int64_t last_seen;
	rtw_asm pose;
	rtw_asm target_asm;
	rtc_target target;
	int have_target;
	int have_last;
	uint64_t last_session, last_seq;
} sub_stream;

struct rtc_subscriber {
	int fd;
	char streams[RTW_MAX_SUB_STREAMS][RTC_MAX_NAME + 1];
	char *streamp[RTW_MAX_SUB_STREAMS];
	int nstreams;
	unsigned content;
	uint64_t cookie;
	int heartbeat_ms;
	int verified;
	int want_targets;
	int64_t next_subscribe_ns, last_resend_ns;
	sub_stream *st[RTC_MAX_STREAMS];
	int nst;
	rtc_pose pose;
	char errmsg[RTW_MAX_DATAGRAM + 1];
	rtc_subscriber_stats stats;
	rtw_arena arena;
	uint8_t buf[RTW_MAX_DATAGRAM + 1];
};

static int sub_send(rtc_subscriber *s, int resend, rtc_err *err)
{
	static const uint8_t zeros[RTW_SUBSCRIBE_MIN];
	rtw_packet pk;
	Retargetd__V1__Subscribe sub = RETARGETD__V1__SUBSCRIBE__INIT;
	uint8_t buf[RTW_MAX_DATAGRAM];
	size_t len;

	rtw_packet_init(&pk);
	sub.n_streams = (size_t)s->nstreams;
	sub.streams = s->streamp;
	sub.content = s->content;
	sub.cookie = s->verified ? s->cookie : 0;
	sub.client_version = RTW_VERSION;
	sub.resend_targets = resend && s->verified;
	pk.body_case = RETARGETD__V1__PACKET__BODY_SUBSCRIBE;
	pk.subscribe = &sub;
	len = rtw_encode(&pk, buf, sizeof buf);
	if (len < RTW_SUBSCRIBE_MIN) {
		/* PROTOCOL.md: pad with 64 - n zero bytes */
		sub.padding.data = (uint8_t *)zeros;
		sub.padding.len = RTW_SUBSCRIBE_MIN - len;
		len = rtw_encode(&pk, buf, sizeof buf);
	}
	if (!len)
		return seterr(err, RTC_ERR_LIMIT, "Subscribe does not fit a datagram");
	if (send_dgram(s->fd, buf, len, &s->stats.refused))
		return seterr(err, RTC_ERR_SEND, "sending Subscribe: %s", strerror(errno));
	s->stats.subscribes++;
	if (sub.resend_targets)
		s->last_resend_ns = rtc_now_ns();
	return 0;
}

int rtc_subscriber_open(rtc_subscriber **out, const char *host, int port,
			const char *const *streams, int nstreams, unsigned content, rtc_err *err)
{
	rtc_subscriber *s;
	int rc;

	*out = NULL;
	if (nstreams < 0 || nstreams > RTW_MAX_SUB_STREAMS || (nstreams && !streams))
		return seterr(err, RTC_ERR_LIMIT, "%d streams named (0..%d allowed)", nstreams,
			      RTW_MAX_SUB_STREAMS);
	for (int i = 0; i < nstreams; i++)
		if (!rtw_name_valid(streams[i]))
			return seterr(err, RTC_ERR_INVALID,
				      "stream name '%.80s' is not 1..%d bytes without control "
				      "characters",
				      streams[i] ? streams[i] : "(null)", RTC_MAX_NAME);
	if (content & ~(RTC_CONTENT_ROTATIONS | RTC_CONTENT_POSITIONS))
		return seterr(err, RTC_ERR_INVALID, "content bits 0x%x: only 1 and 2 exist", content);
	s = calloc(1, sizeof *s);
	if (!s)
		return seterr(err, RTC_ERR_NOMEM, "out of memory");
	if ((rc = open_socket(host, port, RCVBUF_BYTES, &s->fd, err))) {
		free(s);
		return rc;
	}
	for (int i = 0; i < nstreams; i++) {
		snprintf(s->streams[i], sizeof s->streams[i], "%s", streams[i]);
		s->streamp[i] = s->streams[i];
	}
	s->nstreams = nstreams;
	s->content = content;
	s->heartbeat_ms = RTW_HEARTBEAT_MS;
	if ((rc = sub_send(s, 0, err))) {
		rtc_subscriber_close(s);
		return rc;
	}
	s->next_subscribe_ns = rtc_now_ns() + RETRY_MS * NS_PER_MS;
	*out = s;
	return 0;
}

void rtc_subscriber_close(rtc_subscriber *s)
{
	if (!s)
		return;
	if (s->fd >= 0 && s->verified) {
		rtw_packet pk;
		Retargetd__V1__Unsubscribe un = RETARGETD__V1__UNSUBSCRIBE__INIT;
		uint8_t buf[64];
		uint64_t refused = 0;
		rtw_packet_init(&pk);
		un.cookie = s->cookie;
		pk.body_case = RETARGETD__V1__PACKET__BODY_UNSUBSCRIBE;
		pk.unsubscribe = &un;
		size_t len = rtw_encode(&pk, buf, sizeof buf);
		if (len)
			send_dgram(s->fd, buf, len, &refused);
	}
	if (s->fd >= 0)
		close(s->fd);
	for (int i = 0; i < s->nst; i++)
		free(s->st[i]);
	free(s);
}

int rtc_subscriber_fd(const rtc_subscriber *s) { return s->fd; }
int rtc_subscriber_verified(const rtc_subscriber *s) { return s->verified; }
int rtc_subscriber_heartbeat_ms(const rtc_subscriber *s) { return s->heartbeat_ms; }
void rtc_subscriber_get_stats(const rtc_subscriber *s, rtc_subscriber_stats *st)
{
	*st = s->stats;
}

int rtc_subscriber_timeout(const rtc_subscriber *s)
{
	int64_t d = s->next_subscribe_ns - rtc_now_ns();

	if (d <= 0)
		return 0;
	return (int)((d + NS_PER_MS - 1) / NS_PER_MS);
}

static sub_stream *stream_find(const rtc_subscriber *s, const char *name)
{
	for (int i = 0; i < s->nst; i++)
		if (!strcmp(s->st[i]->name, name))
			return s->st[i];
	return NULL;
}

const rtc_target *rtc_subscriber_target(const rtc_subscriber *s, const char *stream)
{
	const sub_stream *t = stream ? stream_find(s, stream) : NULL;
	return t && t->have_target ? &t->target : NULL;
}

/* The state of a stream, created on first sight (the least recently seen
 * one is forgotten when RTC_MAX_STREAMS are tracked). */
static sub_stream *stream_get(rtc_subscriber *s, const char *name)
{
	sub_stream *t = stream_find(s, name);

	if (!t) {
		if (s->nst < RTC_MAX_STREAMS) {
			t = malloc(sizeof *t);
			if (!t)
				return NULL;
			s->st[s->nst++] = t;
		} else {
			t = s->st[0];
			for (int i = 1; i < s->nst; i++)
				if (s->st[i]->last_seen < t->last_seen)
					t = s->st[i];
		}
		memset(t, 0, sizeof *t);
		snprintf(t->name, sizeof t->name, "%s", name);
	}
	t->last_seen = rtc_now_ns();
	return t;
}

static void fill_target(rtc_target *t, const rtw_asm *a)
{
	memset(t, 0, sizeof *t);
	snprintf(t->stream, sizeof t->stream, "%s", a->stream);
	t->skeleton_hash = a->skeleton_hash;
	t->units = (rtc_units)a->units;
	t->up = (rtc_up)a->up;
	t->frame_time = a->frame_time;
	t->njoints = a->njoints;
	for (int j = 0; j < a->njoints; j++) {
		memcpy(t->names[j], a->names[j], sizeof t->names[j]);
		t->parents[j] = a->parents[j];
		memcpy(t->offsets[j], a->offsets[j], sizeof t->offsets[j]);
		memcpy(t->rotation_order[j], a->rot_order[j], sizeof t->rotation_order[j]);
		t->has_position[j] = a->has_position[j];
		t->has_end[j] = a->has_end[j];
		memcpy(t->end_offsets[j], a->end_offsets[j], sizeof t->end_offsets[j]);
	}
	if (!a->has_layout)
		for (int j = 0; j < a->njoints; j++) {
			/* the daemon always sends a layout; be safe anyway */
			memcpy(t->rotation_order[j], "ZYX", 4);
			t->has_position[j] = j == 0;
		}
}

/* Ask for the target skeletons again (at most once a second). */
static int maybe_resend(rtc_subscriber *s, rtc_err *err)
{
	if (!s->want_targets || !s->verified)
		return 0;
	if (s->last_resend_ns && rtc_now_ns() - s->last_resend_ns < RESEND_GAP_NS)
		return 0;
	s->want_targets = 0;
	return sub_send(s, 1, err);
}

static int handle_pose(rtc_subscriber *s, const rtw_packet *p, rtc_event *ev, int64_t now,
		       rtc_err *err)
{
	const Retargetd__V1__Pose *m = p->pose;
	sub_stream *t = stream_get(s, m->stream);
	rtw_asm *a;
	rtw_asm_result r;

	if (!t)
		return 0;
	a = &t->pose;
	int was_open = a->active && a->nhave < a->njoints;
	uint64_t old_session = a->session, old_seq = a->sequence;
	r = rtw_asm_add(a, p);
	if (r == RTW_ASM_MISMATCH) {
		/* the content or the skeleton changed: start afresh */
		rtw_asm_reset(a);
		r = rtw_asm_add(a, p);
	}
	if (was_open && (a->session != old_session || a->sequence != old_seq))
		s->stats.incomplete++;
	switch (r) {
	case RTW_ASM_LATE: s->stats.late++; return 0;
	case RTW_ASM_DUPLICATE: s->stats.duplicates++; return 0;
	case RTW_ASM_COMPLETE: break;
	default: return 0;
	}
	if (t->have_last && a->session == t->last_session && a->sequence > t->last_seq + 1)
		s->stats.lost += a->sequence - t->last_seq - 1;
	t->have_last = 1;
	t->last_session = a->session;
	t->last_seq = a->sequence;

	rtc_pose *o = &s->pose;
	memset(o, 0, sizeof *o);
	o->stream = t->name;
	o->session = a->session;
	o->sequence = a->sequence;
	o->skeleton_hash = a->skeleton_hash;
	o->capture_ns = a->capture_ns;
	o->receive_ns = a->receive_ns;
	o->publish_ns = a->publish_ns;
	o->local_ns = now;
	o->njoints = a->njoints;
	o->parts = (int)a->parts;
	memcpy(o->root, a->root, sizeof o->root);
	o->rotations = a->has_rot ? (const float(*)[4])a->rot : NULL;
	o->positions = a->has_pos ? (const float(*)[3])a->pos : NULL;
	if (a->has_solver) {
		o->solver.iterations = a->iterations;
		o->solver.stress = a->stress;
		o->solver.solve_us = a->solve_us;
		o->solver.deadline_hit = a->deadline_hit;
		o->solver.flips_repaired = a->flips_repaired;
		o->solver.converged = a->converged;
	}
	if (t->have_target && t->target.skeleton_hash == a->skeleton_hash &&
	    t->target.njoints == a->njoints) {
		o->target = &t->target;
	} else {
		s->want_targets = 1;
		int rc = maybe_resend(s, err);
		if (rc)
			return rc;
	}
	s->stats.poses++;
	ev->type = RTC_EV_POSE;
	ev->pose = o;
	return 1;
}

static int handle_target(rtc_subscriber *s, const rtw_packet *p, rtc_event *ev)
{
	sub_stream *t = stream_get(s, p->target->stream);
	rtw_asm_result r;

	if (!t)
		return 0;
	r = rtw_asm_add(&t->target_asm, p);
	if (r == RTW_ASM_MISMATCH) {
		rtw_asm_reset(&t->target_asm);
		r = rtw_asm_add(&t->target_asm, p);
	}
	switch (r) {
	case RTW_ASM_COMPLETE: break;
	case RTW_ASM_INVALID: s->stats.invalid++; return 0;
	case RTW_ASM_DUPLICATE: s->stats.duplicates++; return 0;
	default: return 0;
	}
	fill_target(&t->target, &t->target_asm);
	t->have_target = 1;
	s->stats.targets++;
	ev->type = RTC_EV_TARGET;
	ev->target = &t->target;
	return 1;
}

/* One datagram: 1 and *ev filled, 0 nothing to report, < 0 error. */
static int sub_handle(rtc_subscriber *s, size_t len, rtc_event *ev, rtc_err *err)
{
	rtw_packet *p;
	int64_t now = rtc_now_ns();
	int rc;

	if (len > RTW_MAX_DATAGRAM || rtw_decode(&s->arena, s->buf, len, &p) != RTW_OK) {
		s->stats.invalid++;
		return 0;
	}
	switch (p->body_case) {
	case RETARGETD__V1__PACKET__BODY_COOKIE: {
		int hb = (int)p->cookie->heartbeat_ms;
		s->stats.cookies++;
		s->cookie = p->cookie->cookie;
		s->heartbeat_ms = hb <= 0 ? RTW_HEARTBEAT_MS : hb < 100 ? 100 : hb > 600000 ? 600000 : hb;
		s->verified = 1;
		if ((rc = sub_send(s, 0, err)))
			return rc;
		s->next_subscribe_ns = now + (int64_t)s->heartbeat_ms * NS_PER_MS / 3;
		ev->type = RTC_EV_COOKIE;
		return 1;
	}
	case RETARGETD__V1__PACKET__BODY_POSE: return handle_pose(s, p, ev, now, err);
	case RETARGETD__V1__PACKET__BODY_TARGET: return handle_target(s, p, ev);
	case RETARGETD__V1__PACKET__BODY_ERROR: {
		const Retargetd__V1__Error *e = p->error;
		s->stats.errors++;
		snprintf(s->errmsg, sizeof s->errmsg, "%s", e->message ? e->message : "");
		if (e->code == RETARGETD__V1__ERROR__CODE__TOO_MANY_SUBSCRIBERS) {
			/* not subscribed: ask again later, with a new cookie */
			s->verified = 0;
			s->next_subscribe_ns = now + REFUSED_BACKOFF_MS * NS_PER_MS;
		}
		ev->type = RTC_EV_ERROR;
		ev->error_code = e->code;
		ev->error_message = s->errmsg;
		return 1;
	}
	default: s->stats.invalid++; return 0;
	}
}

/* Heartbeats, first Subscribes and target requests that are due. */
static int sub_timers(rtc_subscriber *s, rtc_err *err)
{
	int64_t now = rtc_now_ns();
	int rc;

	if (now >= s->next_subscribe_ns) {
		int resend = s->want_targets && s->verified &&
			     (!s->last_resend_ns || now - s->last_resend_ns >= RESEND_GAP_NS);
		if ((rc = sub_send(s, resend, err)))
			return rc;
		if (resend)
			s->want_targets = 0;
		s->next_subscribe_ns =
			now + (s->verified ? (int64_t)s->heartbeat_ms * NS_PER_MS / 3
					   : RETRY_MS * NS_PER_MS);
	}
	return maybe_resend(s, err);
}

int rtc_subscriber_next(rtc_subscriber *s, int timeout_ms, rtc_event *ev, rtc_err *err)
{
	int64_t deadline = timeout_ms < 0 ? INT64_MAX : rtc_now_ns() + timeout_ms * NS_PER_MS;
	int rc;

	memset(ev, 0, sizeof *ev);
	for (;;) {
		if ((rc = sub_timers(s, err)))
			return rc;
		ssize_t n = recv(s->fd, s->buf, sizeof s->buf, MSG_DONTWAIT | MSG_TRUNC);
		if (n >= 0) {
			if ((rc = sub_handle(s, (size_t)n, ev, err)))
				return rc;
			continue;
		}
		if (errno == ECONNREFUSED) {
			/* our last Subscribe found nobody listening (the daemon is
			 * down or restarting): ask again soon, not a heartbeat
			 * later, so that a restarted daemon is back quickly */
			s->stats.refused++;
			int64_t soon = rtc_now_ns() + REFUSED_RETRY_MS * NS_PER_MS;
			if (s->next_subscribe_ns > soon)
				s->next_subscribe_ns = soon;
			continue;
		}
		if (errno == EINTR)
			return 0;
		if (errno != EAGAIN && errno != EWOULDBLOCK)
			return seterr(err, RTC_ERR_RECV, "receiving: %s", strerror(errno));
		int64_t now = rtc_now_ns();
		if (now >= deadline)
			return 0;
		int64_t wake = deadline < s->next_subscribe_ns ? deadline : s->next_subscribe_ns;
		int64_t wait_ms = (wake - now + NS_PER_MS - 1) / NS_PER_MS;
		if (wait_ms < 0)
			wait_ms = 0;
		if (wait_ms > 60000)
			wait_ms = 60000;
		struct pollfd pfd = {s->fd, POLLIN, 0};
		if (poll(&pfd, 1, (int)wait_ms) < 0) {
			if (errno == EINTR)
				return 0;
			return seterr(err, RTC_ERR_RECV, "poll: %s", strerror(errno));
		}
	}
}
