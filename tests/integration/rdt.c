#include "rdt.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "rt_math.h"

int rdt_failures;
const char *rdt_daemon_env;

void rdt_note(const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	fputs("# ", stderr);
	vfprintf(stderr, fmt, ap);
	fputc('\n', stderr);
	va_end(ap);
}

int64_t rdt_now_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

void rdt_sleep_ms(int ms)
{
	struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000};
	while (nanosleep(&ts, &ts) && errno == EINTR)
		;
}

/* ------------------------------------------------------------ daemon */

int rdt_free_port(void)
{
	int fd = socket(AF_INET, SOCK_DGRAM, 0);
	struct sockaddr_in a = {.sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
	socklen_t l = sizeof a;
	if (fd < 0 || bind(fd, (struct sockaddr *)&a, sizeof a) ||
	    getsockname(fd, (struct sockaddr *)&a, &l))
		return -1;
	close(fd);
	return ntohs(a.sin_port);
}

char *rdt_control(rdt_daemon *d, const char *cmd)
{
	struct sockaddr_un sa = {.sun_family = AF_UNIX};
	memcpy(sa.sun_path, d->control, strlen(d->control) + 1);
	int fd = socket(AF_UNIX, SOCK_STREAM, 0);
	if (fd < 0)
		return NULL;
	if (connect(fd, (struct sockaddr *)&sa, sizeof sa)) {
		close(fd);
		return NULL;
	}
	char line[64];
	int n = snprintf(line, sizeof line, "%s\n", cmd);
	if (write(fd, line, (size_t)n) != n) {
		close(fd);
		return NULL;
	}
	size_t cap = 1 << 16, len = 0;
	char *buf = malloc(cap);
	for (;;) {
		if (len + 4096 > cap) {
			cap *= 2;
			buf = realloc(buf, cap);
		}
		struct pollfd p = {.fd = fd, .events = POLLIN};
		if (poll(&p, 1, 3000) <= 0)
			break;
		ssize_t k = read(fd, buf + len, cap - len - 1);
		if (k <= 0)
			break;
		len += (size_t)k;
	}
	close(fd);
	buf[len] = 0;
	if (!len) {
		free(buf);
		return NULL;
	}
	return buf;
}

long long rdt_counter(rdt_daemon *d, const char *key)
{
	char *t = rdt_control(d, "counters");
	if (!t)
		return -1;
	long long v = -1;
	size_t kl = strlen(key);
	for (char *l = t; l && *l;) {
		char *nl = strchr(l, '\n');
		if (!strncmp(l, key, kl) && l[kl] == ' ') {
			v = strtoll(l + kl + 1, NULL, 10);
			break;
		}
		l = nl ? nl + 1 : NULL;
	}
	free(t);
	return v;
}

int rdt_daemon_start(rdt_daemon *d, const char *exe, const char *const *args)
{
	memset(d, 0, sizeof *d);
	snprintf(d->dir, sizeof d->dir, "/tmp/rdt.XXXXXX");
	if (!mkdtemp(d->dir))
		return -1;
	snprintf(d->control, sizeof d->control, "%s/control", d->dir);
	snprintf(d->log, sizeof d->log, "%s/retargetd.log", d->dir);
	d->port = rdt_free_port();
	char listen[64];
	snprintf(listen, sizeof listen, "127.0.0.1:%d", d->port);
	const char *argv[64];
	int n = 0;
	argv[n++] = exe;
	argv[n++] = "--listen";
	argv[n++] = listen;
	argv[n++] = "--control";
	argv[n++] = d->control;
	/* the tests must not depend on /etc/retargetd: an empty config
	 * unless the test gives its own */
	int has_config = 0;
	for (int i = 0; args && args[i]; i++)
		has_config |= !strcmp(args[i], "--config");
	char empty[100];
	if (!has_config) {
		snprintf(empty, sizeof empty, "%s/empty.conf", d->dir);
		FILE *f = fopen(empty, "w");
		if (f)
			fclose(f);
		argv[n++] = "--config";
		argv[n++] = empty;
	}
	for (int i = 0; args && args[i] && n < 62; i++)
		argv[n++] = args[i];
	argv[n] = NULL;
	pid_t pid = fork();
	if (pid < 0)
		return -1;
	if (pid == 0) {
		int fd = open(d->log, O_WRONLY | O_CREAT | O_TRUNC, 0644);
		if (fd >= 0) {
			dup2(fd, 2);
			close(fd);
		}
		if (rdt_daemon_env)
			putenv((char *)rdt_daemon_env);
		execv(exe, (char *const *)argv);
		_exit(127);
	}
	d->pid = pid;
	for (int i = 0; i < 100; i++) {
		char *t = rdt_control(d, "counters");
		if (t) {
			free(t);
			return 0;
		}
		int st;
		if (waitpid(pid, &st, WNOHANG) == pid) {
			d->pid = 0;
			rdt_daemon_dump_log(d);
			return -1;
		}
		rdt_sleep_ms(50);
	}
	rdt_daemon_stop(d);
	return -1;
}

void rdt_daemon_signal(rdt_daemon *d, int sig)
{
	if (d->pid > 0)
		kill(d->pid, sig);
}

void rdt_daemon_dump_log(rdt_daemon *d)
{
	FILE *f = fopen(d->log, "r");
	if (!f)
		return;
	char line[1024];
	fprintf(stderr, "--- %s\n", d->log);
	while (fgets(line, sizeof line, f))
		fputs(line, stderr);
	fprintf(stderr, "---\n");
	fclose(f);
}

int rdt_daemon_stop(rdt_daemon *d)
{
	int rc = -1;
	if (d->pid > 0) {
		kill(d->pid, SIGTERM);
		int st = 0;
		for (int i = 0; i < 100; i++) {
			if (waitpid(d->pid, &st, WNOHANG) == d->pid) {
				rc = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
				break;
			}
			rdt_sleep_ms(50);
		}
		if (rc < 0) {
			kill(d->pid, SIGKILL);
			waitpid(d->pid, &st, 0);
		}
		d->pid = 0;
	}
	struct stat sb;
	if (rc != 0 || rdt_failures)
		rdt_daemon_dump_log(d);
	if (!stat(d->control, &sb))
		rc = rc ? rc : 99; /* the socket must be gone after a clean stop */
	unlink(d->log);
	char empty[100];
	snprintf(empty, sizeof empty, "%s/empty.conf", d->dir);
	unlink(empty);
	rmdir(d->dir);
	return rc;
}

/* ------------------------------------------------------------ sender */

static int udp_to(int port, struct sockaddr_in *to)
{
	int fd = socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
	memset(to, 0, sizeof *to);
	to->sin_family = AF_INET;
	to->sin_port = htons((uint16_t)port);
	to->sin_addr.s_addr = htonl(INADDR_LOOPBACK);
	struct sockaddr_in any = {.sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
	if (fd >= 0 && bind(fd, (struct sockaddr *)&any, sizeof any)) {
		close(fd);
		return -1;
	}
	int big = 4 << 20;
	setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &big, sizeof big);
	return fd;
}

static uint64_t rnd64(void)
{
	uint64_t v = 0;
	int fd = open("/dev/urandom", O_RDONLY);
	if (fd >= 0) {
		if (read(fd, &v, sizeof v) != (ssize_t)sizeof v)
			v = 0;
		close(fd);
	}
	return v ? v : 0x1234567887654321ull;
}

/* A float as the wire carries it: proto3 does not send a field equal to
 * zero, so -0 arrives as +0, and the skeleton hash (over the bits) must
 * be computed over +0. CMU files have "-0.00000" offsets. */
static float wire_float(double v)
{
	float f = (float)v;
	return f == 0 ? 0.0f : f;
}

int rdt_sender_open(rdt_sender *s, const char *bvh, const char *stream, int port)
{
	memset(s, 0, sizeof *s);
	rt_err err;
	if (rt_bvh_load(bvh, &s->bvh, &err)) {
		fprintf(stderr, "%s\n", err.msg);
		return -1;
	}
	snprintf(s->stream, sizeof s->stream, "%s", stream);
	s->session = rnd64();
	const rt_skeleton *k = &s->bvh.skel;
	/* the BVH's joints, then one "<joint>_end" per non-zero End Site, in
	 * joint order (PROTOCOL.md "End Sites") */
	int n = 0;
	for (int j = 0; j < k->njoints; j++, n++) {
		const rt_joint *J = &k->joints[j];
		snprintf(s->names[n], sizeof s->names[n], "%s", J->name);
		s->parents[n] = J->parent;
		for (int i = 0; i < 3; i++)
			s->offsets[n][i] = wire_float(J->offset[i]);
		int r = 0;
		for (int c = 0; c < J->nchan; c++)
			if (J->chan[c] >= RT_CH_XROT)
				s->rot[n][r++] = (char)('X' + J->chan[c] - RT_CH_XROT);
		s->rot[n][r] = 0;
		s->haspos[n] = (unsigned char)rt_joint_has_pos(J);
	}
	int endj[RT_MAX_JOINTS];
	for (int j = 0; j < k->njoints; j++) {
		endj[j] = -1;
		const rt_joint *J = &k->joints[j];
		if (!J->has_end || rt_v3norm(J->end_offset) == 0)
			continue;
		endj[j] = n;
		snprintf(s->names[n], sizeof s->names[n], "%s_end", J->name);
		s->parents[n] = j;
		for (int i = 0; i < 3; i++)
			s->offsets[n][i] = wire_float(J->end_offset[i]);
		s->rot[n][0] = 0;
		s->haspos[n] = 0;
		n++;
	}
	s->nann = n;
	const char *nm[RTW_MAX_JOINTS];
	for (int j = 0; j < n; j++)
		nm[j] = s->names[j];
	s->hash = rtw_skeleton_hash(n, nm, s->parents, (const float(*)[3])s->offsets);
	s->pos = calloc((size_t)s->bvh.nframes, sizeof *s->pos);
	double (*p)[3] = calloc(RT_MAX_JOINTS, sizeof *p), (*e)[3] = calloc(RT_MAX_JOINTS, sizeof *e);
	for (int f = 0; f < s->bvh.nframes; f++) {
		rt_skel_fk(k, s->bvh.motion + (size_t)f * (size_t)k->nchannels, p, NULL, e);
		for (int j = 0; j < k->njoints; j++) {
			for (int i = 0; i < 3; i++)
				s->pos[f][j][i] = (float)p[j][i];
			if (endj[j] >= 0)
				for (int i = 0; i < 3; i++)
					s->pos[f][endj[j]][i] = (float)e[j][i];
		}
	}
	free(p);
	free(e);
	s->fd = udp_to(port, &s->to);
	return s->fd < 0 ? -1 : 0;
}

static void zup(float v[3])
{
	float y = v[1], z = v[2];
	v[1] = z == 0 ? 0.0f : -z; /* no -0: see wire_float */
	v[2] = y;
}

void rdt_sender_to_zup(rdt_sender *s)
{
	for (int j = 0; j < s->nann; j++)
		zup(s->offsets[j]);
	for (int f = 0; f < s->bvh.nframes; f++)
		for (int j = 0; j < s->nann; j++)
			zup(s->pos[f][j]);
	const char *nm[RTW_MAX_JOINTS];
	for (int j = 0; j < s->nann; j++)
		nm[j] = s->names[j];
	s->hash = rtw_skeleton_hash(s->nann, nm, s->parents, (const float(*)[3])s->offsets);
	s->up_z = 1;
}

void rdt_sender_close(rdt_sender *s)
{
	if (s->fd >= 0)
		close(s->fd);
	free(s->pos);
	rt_bvh_free(&s->bvh);
	s->fd = -1;
	s->pos = NULL;
}

int rdt_sender_send_raw(rdt_sender *s, const void *buf, size_t len)
{
	s->datagrams++;
	return sendto(s->fd, buf, len, 0, (struct sockaddr *)&s->to, sizeof s->to) == (ssize_t)len
		       ? 0
		       : -1;
}

unsigned rdt_rnd100(unsigned *x)
{
	*x = *x * 1103515245u + 12345u;
	return (*x >> 8) % 100;
}

int rdt_emit_faulty(void *ctx, const uint8_t *dg, size_t len)
{
	rdt_faulty *f = ctx;
	unsigned r = rdt_rnd100(&f->seed);
	if (r < 10) {
		f->dropped++;
		return 0;
	}
	if (r < 20 && !f->held_len) {
		memcpy(f->held, dg, len);
		f->held_len = len;
		f->reordered++;
		return 0;
	}
	rdt_sender_send_raw(f->s, dg, len);
	f->sent++;
	if (r < 30) {
		rdt_sender_send_raw(f->s, dg, len);
		f->duplicated++;
	}
	if (f->held_len && r >= 20) {
		rdt_sender_send_raw(f->s, f->held, f->held_len);
		f->held_len = 0;
	}
	return 0;
}

static int emit_send(void *ctx, const uint8_t *dg, size_t len)
{
	return rdt_sender_send_raw(ctx, dg, len);
}

int rdt_sender_announce(rdt_sender *s)
{
	Retargetd__V1__Joint jv[RTW_MAX_JOINTS], *jp[RTW_MAX_JOINTS];
	char *ro[RTW_MAX_JOINTS];
	protobuf_c_boolean hp[RTW_MAX_JOINTS];
	for (int j = 0; j < s->nann; j++) {
		Retargetd__V1__Joint ji = RETARGETD__V1__JOINT__INIT;
		ji.name = s->names[j];
		ji.parent = s->parents[j];
		ji.ox = s->offsets[j][0];
		ji.oy = s->offsets[j][1];
		ji.oz = s->offsets[j][2];
		jv[j] = ji;
		jp[j] = &jv[j];
		ro[j] = s->rot[j];
		hp[j] = s->haspos[j];
	}
	Retargetd__V1__Announce a = RETARGETD__V1__ANNOUNCE__INIT;
	a.stream = s->stream;
	a.session = s->session;
	a.units = RETARGETD__V1__UNITS__UNITS_CMU;
	a.up = s->up_z ? RETARGETD__V1__UP_AXIS__UP_Z : RETARGETD__V1__UP_AXIS__UP_Y;
	a.njoints = (uint32_t)s->nann;
	a.n_joints = (size_t)s->nann;
	a.joints = jp;
	a.skeleton_hash = s->hash;
	a.frame_time = (float)s->bvh.frame_time;
	a.n_rotation_order = (size_t)s->nann;
	a.rotation_order = ro;
	a.n_has_position = (size_t)s->nann;
	a.has_position = hp;
	a.n_anchors = 3 * (size_t)s->nanchors;
	a.anchors = &s->anchors[0][0];
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE;
	p.announce = &a;
	return rtw_split(&p, emit_send, s);
}

int rdt_sender_frame(rdt_sender *s, int f, uint64_t seq, int64_t capture_ns, rtw_emit_fn emit,
		     void *ctx)
{
	Retargetd__V1__Frame fr = RETARGETD__V1__FRAME__INIT;
	fr.stream = s->stream;
	fr.session = s->session;
	fr.sequence = seq;
	fr.capture_ns = capture_ns;
	fr.njoints = (uint32_t)s->nann;
	fr.n_positions = (size_t)s->nann * 3;
	fr.positions = &s->pos[f][0][0];
	fr.skeleton_hash = s->hash;
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_FRAME;
	p.frame = &fr;
	return rtw_split(&p, emit ? emit : emit_send, emit ? ctx : s);
}

int rdt_sender_distances(rdt_sender *s, uint64_t seq, int64_t capture_ns, const uint32_t *a,
                         const uint32_t *b, const float *d, const float *c, int n, rtw_emit_fn emit,
                         void *ctx)
{
	Retargetd__V1__DistanceFrame df = RETARGETD__V1__DISTANCE_FRAME__INIT;
	df.stream = s->stream;
	df.session = s->session;
	df.sequence = seq;
	df.capture_ns = capture_ns;
	df.skeleton_hash = s->hash;
	df.n_node_a = df.n_node_b = df.n_distance = df.n_confidence = (size_t)n;
	df.node_a = (uint32_t *)a;
	df.node_b = (uint32_t *)b;
	df.distance = (float *)d;
	df.confidence = (float *)c;
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_DISTANCES;
	p.distances = &df;
	return rtw_split(&p, emit ? emit : emit_send, emit ? ctx : s);
}

int rdt_sender_suit(rdt_sender *s, const rt_suit *u, int f, double sigma, double dropout,
                    rt_suit_rng *g, uint64_t seq, rtw_emit_fn emit, void *ctx)
{
	static rt_dist_meas m[RT_SUIT_MAX_MEAS];
	static uint32_t a[RT_SUIT_MAX_MEAS], b[RT_SUIT_MAX_MEAS];
	static float d[RT_SUIT_MAX_MEAS], c[RT_SUIT_MAX_MEAS];
	static double pos[RT_MAX_JOINTS][3];
	const rt_skeleton *k = &s->bvh.skel;
	rt_skel_fk(k, s->bvh.motion + (size_t)f * (size_t)k->nchannels, pos, NULL, NULL);
	int n = rt_suit_measure(u, (const double(*)[3])pos, sigma, dropout, g, m, RT_SUIT_MAX_MEAS);
	for (int i = 0; i < n; i++) {
		a[i] = (uint32_t)m[i].a;
		b[i] = RT_IS_ANCHOR_NODE(m[i].b)
		           ? RTW_ANCHOR_NODE + (uint32_t)RT_ANCHOR_INDEX(m[i].b)
		           : (uint32_t)m[i].b;
		d[i] = (float)m[i].d;
		c[i] = (float)m[i].conf;
	}
	return rdt_sender_distances(s, seq, rdt_now_ns(), a, b, d, c, n, emit, ctx);
}

int rdt_sender_suit_anchors(rdt_sender *s, const rt_suit *u)
{
	s->nanchors = u->nanchors;
	for (int k = 0; k < u->nanchors; k++) {
		for (int i = 0; i < 3; i++)
			s->anchors[k][i] = (float)u->anchor[k][i];
		if (s->up_z) /* the suit's anchors are Y up */
			zup(s->anchors[k]);
	}
	return rdt_sender_announce(s);
}

int rdt_sender_poll(rdt_sender *s)
{
	static rtw_arena arena;
	uint8_t buf[2048];
	int n = 0;
	for (;;) {
		ssize_t k = recv(s->fd, buf, sizeof buf, MSG_DONTWAIT);
		if (k <= 0)
			break;
		rtw_packet *p;
		if (rtw_decode(&arena, buf, (size_t)k, &p) == RTW_OK &&
		    p->body_case == RETARGETD__V1__PACKET__BODY_ANNOUNCE_REQUEST &&
		    !strcmp(p->announce_request->stream, s->stream)) {
			s->announce_requests++;
			rdt_sender_announce(s);
			n++;
		}
	}
	return n;
}

/* -------------------------------------------------------- subscriber */

int rdt_sub_subscribe(rdt_sub *u, int resend_targets)
{
	Retargetd__V1__Subscribe sb = RETARGETD__V1__SUBSCRIBE__INIT;
	sb.n_streams = (size_t)u->nnames;
	sb.streams = (char **)u->names;
	sb.content = u->content;
	sb.cookie = u->cookie;
	sb.client_version = 1;
	sb.resend_targets = resend_targets;
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_SUBSCRIBE;
	p.subscribe = &sb;
	uint8_t pad[64] = {0};
	uint8_t buf[RTW_MAX_DATAGRAM];
	size_t n = rtw_encode(&p, buf, sizeof buf);
	if (n < RTW_SUBSCRIBE_MIN) {
		/* padding = 64 - n zero bytes (PROTOCOL.md 3.2) */
		sb.padding.len = RTW_SUBSCRIBE_MIN - n;
		sb.padding.data = pad;
		n = rtw_encode(&p, buf, sizeof buf);
	}
	u->last_request_len = n;
	u->last_hb_ns = rdt_now_ns();
	return sendto(u->fd, buf, n, 0, (struct sockaddr *)&u->to, sizeof u->to) == (ssize_t)n ? 0
												 : -1;
}

int rdt_sub_open(rdt_sub *u, int port, const char *const *streams, int n, unsigned content)
{
	memset(u, 0, sizeof *u);
	u->fd = udp_to(port, &u->to);
	if (u->fd < 0)
		return -1;
	u->content = content;
	u->nnames = n;
	for (int i = 0; i < n && i < 8; i++)
		u->names[i] = streams[i];
	u->arena = malloc(sizeof *u->arena);
	u->heartbeat = 1;
	u->echo = 1;
	return rdt_sub_subscribe(u, 0);
}

void rdt_sub_close(rdt_sub *u, int unsubscribe)
{
	if (unsubscribe && u->cookie) {
		Retargetd__V1__Unsubscribe us = RETARGETD__V1__UNSUBSCRIBE__INIT;
		us.cookie = u->cookie;
		rtw_packet p;
		rtw_packet_init(&p);
		p.body_case = RETARGETD__V1__PACKET__BODY_UNSUBSCRIBE;
		p.unsubscribe = &us;
		uint8_t buf[64];
		size_t k = rtw_encode(&p, buf, sizeof buf);
		sendto(u->fd, buf, k, 0, (struct sockaddr *)&u->to, sizeof u->to);
	}
	if (u->fd >= 0)
		close(u->fd);
	u->fd = -1;
	for (int i = 0; i < u->nstreams; i++)
		free(u->st[i]);
	u->nstreams = 0;
	free(u->arena);
	u->arena = NULL;
}

rdt_sstream *rdt_sub_stream(rdt_sub *u, const char *name)
{
	for (int i = 0; i < u->nstreams; i++)
		if (!strcmp(u->st[i]->name, name))
			return u->st[i];
	return NULL;
}

static rdt_sstream *stream_of(rdt_sub *u, const char *name)
{
	rdt_sstream *s = rdt_sub_stream(u, name);
	if (s || u->nstreams >= RDT_MAX_STREAMS)
		return s;
	s = calloc(1, sizeof *s);
	snprintf(s->name, sizeof s->name, "%s", name);
	u->st[u->nstreams++] = s;
	return s;
}

static void on_datagram(rdt_sub *u, const uint8_t *buf, size_t len)
{
	rtw_packet *p;
	u->datagrams++;
	if (rtw_decode(u->arena, buf, len, &p) != RTW_OK) {
		u->invalid++;
		return;
	}
	switch (p->body_case) {
	case RETARGETD__V1__PACKET__BODY_COOKIE:
		u->cookies++;
		u->last_cookie_len = len;
		u->cookie = p->cookie->cookie;
		if (u->echo) {
			u->verified = 1;
			rdt_sub_subscribe(u, 0);
		}
		break;
	case RETARGETD__V1__PACKET__BODY_ERROR:
		u->errors++;
		u->last_error = p->error->code;
		break;
	case RETARGETD__V1__PACKET__BODY_TARGET: {
		rdt_sstream *s = stream_of(u, p->target->stream);
		if (!s)
			break;
		if (rtw_asm_add(&s->tgt, p) != RTW_ASM_COMPLETE)
			break;
		rdt_target *t = &s->target;
		const rtw_asm *a = &s->tgt;
		t->have = 1;
		t->hash = a->skeleton_hash;
		t->njoints = a->njoints;
		t->units = a->units;
		t->up = a->up;
		for (int j = 0; j < a->njoints; j++) {
			memcpy(t->names[j], a->names[j], sizeof t->names[j]);
			t->parents[j] = a->parents[j];
			memcpy(t->offsets[j], a->offsets[j], sizeof t->offsets[j]);
			memcpy(t->rot[j], a->rot_order[j], sizeof t->rot[j]);
			t->haspos[j] = a->has_position[j];
			t->has_end[j] = a->has_end[j];
			memcpy(t->end_offsets[j], a->end_offsets[j], sizeof t->end_offsets[j]);
		}
		s->targets++;
		/* a target received again must be accepted again */
		rtw_asm_reset(&s->tgt);
		break;
	}
	case RETARGETD__V1__PACKET__BODY_POSE: {
		rdt_sstream *s = stream_of(u, p->pose->stream);
		if (!s)
			break;
		if (rtw_asm_add(&s->pose, p) != RTW_ASM_COMPLETE)
			break;
		const rtw_asm *a = &s->pose;
		if (a->session != s->session) {
			s->session = a->session;
			s->sessions_seen++;
			memset(s->got, 0, sizeof s->got);
		}
		int64_t now = rdt_now_ns();
		s->poses++;
		s->lat_sum_ns += now - a->publish_ns;
		if (!s->first_pose_ns)
			s->first_pose_ns = now;
		s->last_pose_ns = now;
		s->deadline_hits += a->deadline_hit;
		s->njoints = a->njoints;
		if (a->sequence < RDT_MAX_FRAMES) {
			uint64_t q = a->sequence;
			s->got[q] = 1;
			memcpy(s->pos[q], a->pos, sizeof(float[3]) * (size_t)a->njoints);
			memcpy(s->rot[q], a->rot, sizeof(float[4]) * (size_t)a->njoints);
			memcpy(s->root[q], a->root, sizeof s->root[q]);
			s->iters[q] = a->iterations;
			s->dl[q] = (unsigned char)a->deadline_hit;
			s->stress[q] = a->stress;
		}
		break;
	}
	default: u->other++; break;
	}
}

int rdt_sub_pump(rdt_sub *u, int ms)
{
	int64_t end = rdt_now_ns() + (int64_t)ms * 1000000;
	int n = 0;
	for (;;) {
		int64_t now = rdt_now_ns();
		if (u->heartbeat && u->cookie && u->echo && now - u->last_hb_ns > 1000000000LL)
			rdt_sub_subscribe(u, 0);
		int left = (int)((end - now) / 1000000);
		if (left < 0)
			left = 0;
		struct pollfd pf = {.fd = u->fd, .events = POLLIN};
		if (poll(&pf, 1, left) <= 0) {
			if (rdt_now_ns() >= end)
				break;
			continue;
		}
		uint8_t buf[2048];
		for (;;) {
			ssize_t k = recv(u->fd, buf, sizeof buf, MSG_DONTWAIT);
			if (k < 0)
				break;
			on_datagram(u, buf, (size_t)k);
			n++;
		}
		if (rdt_now_ns() >= end)
			break;
	}
	return n;
}

/* ----------------------------------------------------------- offline */

int rdt_offline_run(rdt_offline *o, const char *bvh, const char *const *scales)
{
	return rdt_offline_run_frames(o, bvh, scales, NULL, 0);
}

int rdt_offline_run_frames(rdt_offline *o, const char *bvh, const char *const *scales,
			   const int *frames, int nsel)
{
	memset(o, 0, sizeof *o);
	rt_err err;
	if (rt_bvh_load(bvh, &o->bvh, &err)) {
		fprintf(stderr, "%s\n", err.msg);
		return -1;
	}
	if (frames) {
		/* keep the selected frames only */
		size_t nc = (size_t)o->bvh.skel.nchannels;
		double *m = calloc((size_t)nsel * nc, sizeof(double));
		for (int i = 0; i < nsel; i++)
			memcpy(m + (size_t)i * nc, o->bvh.motion + (size_t)frames[i] * nc,
			       nc * sizeof(double));
		free(o->bvh.motion);
		o->bvh.motion = m;
		o->bvh.nframes = nsel;
	}
	o->tgt = o->bvh.skel;
	int map[RT_MAX_JOINTS];
	for (int j = 0; j < o->tgt.njoints; j++)
		map[j] = j;
	for (int i = 0; scales && scales[i]; i++)
		if (rt_skel_scale_arg(&o->tgt, scales[i], &err) < 0) {
			fprintf(stderr, "%s\n", err.msg);
			return -1;
		}
	if (rt_rig_build(&o->rig, &o->bvh.skel, &o->tgt, map, &err)) {
		fprintf(stderr, "%s\n", err.msg);
		return -1;
	}
	/* legs as the retarget tool picks them: lowest leaves over the take */
	const rt_skeleton *src = &o->bvh.skel;
	double (*acc)[3] = calloc(RT_MAX_POINTS, sizeof *acc), (*pts)[3] = calloc(RT_MAX_POINTS, sizeof *pts);
	double (*pos)[3] = calloc(RT_MAX_JOINTS, sizeof *pos), (*end)[3] = calloc(RT_MAX_JOINTS, sizeof *end);
	int used = 0;
	for (int f = 0; f < o->bvh.nframes; f += 1 + o->bvh.nframes / 200, used++) {
		rt_skel_fk(src, o->bvh.motion + (size_t)f * (size_t)src->nchannels, pos, NULL, end);
		rt_rig_src_points(&o->rig, (const double(*)[3])pos, (const double(*)[3])end, pts);
		for (int p = 0; p < o->rig.np; p++)
			rt_v3add(acc[p], acc[p], pts[p]);
	}
	for (int p = 0; p < o->rig.np; p++)
		rt_v3scale(acc[p], acc[p], 1.0 / used);
	rt_rig_set_reference(&o->rig, (const double(*)[3])acc);
	free(acc);
	free(pts);
	free(end);
	rt_retarget_opts ro;
	rt_retarget_opts_default(&ro);
	ro.budget_ms = 0; /* what is computed, not how fast: no deadline */
	rt_retargeter r;
	if (rt_retargeter_init(&r, &o->rig, &ro, &err)) {
		fprintf(stderr, "%s\n", err.msg);
		return -1;
	}
	o->nframes = o->bvh.nframes;
	o->pos = calloc((size_t)o->nframes, sizeof *o->pos);
	double *tf = calloc((size_t)o->tgt.nchannels, sizeof(double));
	for (int f = 0; f < o->nframes; f++) {
		rt_retarget_frame(&r, o->bvh.motion + (size_t)f * (size_t)src->nchannels, tf, NULL);
		rt_skel_fk(&o->tgt, tf, o->pos[f], NULL, NULL);
	}
	o->height = o->rig.height_tgt;
	free(tf);
	free(pos);
	rt_retargeter_free(&r);
	return 0;
}

void rdt_offline_free(rdt_offline *o)
{
	free(o->pos);
	rt_rig_free(&o->rig);
	rt_bvh_free(&o->bvh);
	o->pos = NULL;
}

double rdt_offline_err(const rdt_offline *o, int f, const float (*pos)[3], int njoints)
{
	double m = 0;
	for (int j = 0; j < njoints && j < o->tgt.njoints; j++) {
		double d[3];
		for (int i = 0; i < 3; i++)
			d[i] = pos[j][i] - o->pos[f][j][i];
		m = fmax(m, rt_v3norm(d));
	}
	return m / o->height;
}
