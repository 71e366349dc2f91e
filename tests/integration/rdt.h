/* retargetd integration tests: support code.
 *
 * The tests talk to a real retargetd over loopback with their own minimal
 * implementation of the protocol (rtw_* from proto/), independent of
 * libretarget-client, so they check the daemon against PROTOCOL.md rather
 * than against another implementation of the same reading of it.
 *
 *   rdt_daemon   start retargetd on a free port and a temporary control
 *                socket, read its counters, stop it
 *   rdt_sender   replay a BVH take as a stream (FK positions, End Sites as
 *                "<parent>_end" joints, the BVH's channel layout)
 *   rdt_sub      subscribe (cookie echo, heartbeats), reassemble poses and
 *                target skeletons, keep every pose's positions by sequence
 *   rdt_offline  the same take retargeted in-process (the retarget tool's
 *                pipeline), for comparison
 */
#ifndef RDT_H
#define RDT_H

#include <netinet/in.h>
#include <stdint.h>
#include <stdio.h>
#include <sys/types.h>

#include "rt_bvh.h"
#include "rt_retarget.h"
#include "rt_suit.h"
#include "rt_wire.h"

#define RDT_MAX_FRAMES 1024
#define RDT_MAX_STREAMS 8

/* Test outcome helpers: print and count, never abort half-way (a daemon
 * must always be stopped). */
extern int rdt_failures;
#define RDT_CHECK(cond, ...)                                                                       \
	do {                                                                                       \
		if (!(cond)) {                                                                     \
			rdt_failures++;                                                            \
			fprintf(stderr, "FAIL %s:%d: ", __FILE__, __LINE__);                       \
			fprintf(stderr, __VA_ARGS__);                                              \
			fputc('\n', stderr);                                                       \
		}                                                                                  \
	} while (0)
void rdt_note(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

int64_t rdt_now_ns(void);
void rdt_sleep_ms(int ms);

/* ------------------------------------------------------------ daemon */

typedef struct rdt_daemon {
	pid_t pid;
	int port;
	char dir[64];
	char control[100];
	char log[100];
} rdt_daemon;

/* An environment entry ("NAME=VALUE") the daemon is started with, or
 * NULL. */
extern const char *rdt_daemon_env;

/* Start `retargetd --listen 127.0.0.1:PORT --control DIR/control ARGS...`
 * (args NULL-terminated) with stderr to DIR/retargetd.log, and wait until
 * its control socket answers. 0 or -1. */
int rdt_daemon_start(rdt_daemon *d, const char *exe, const char *const *args);
/* SIGTERM and wait; returns the exit status (0 expected) or -1. */
int rdt_daemon_stop(rdt_daemon *d);
/* Send signal sig (SIGHUP). */
void rdt_daemon_signal(rdt_daemon *d, int sig);
/* A counter from "counters"; -1 if absent or the daemon did not answer. */
long long rdt_counter(rdt_daemon *d, const char *key);
/* The whole answer to a control command (malloc'd, NULL on failure). */
char *rdt_control(rdt_daemon *d, const char *cmd);
/* Print the daemon's log to stderr (on failure). */
void rdt_daemon_dump_log(rdt_daemon *d);
/* A free UDP port on 127.0.0.1. */
int rdt_free_port(void);

/* ------------------------------------------------------------ sender */

typedef struct rdt_sender {
	int fd;
	struct sockaddr_in to;
	char stream[RTW_MAX_NAME + 1];
	uint64_t session;
	rt_bvh bvh;
	int nann; /* announced joints (BVH joints, then End Site joints) */
	char names[RTW_MAX_JOINTS][RTW_MAX_NAME + 1];
	int parents[RTW_MAX_JOINTS];
	float offsets[RTW_MAX_JOINTS][3];
	char rot[RTW_MAX_JOINTS][4];
	unsigned char haspos[RTW_MAX_JOINTS];
	uint32_t hash;
	int up_z; /* announce Z up (rdt_sender_to_zup) */
	float (*pos)[RTW_MAX_JOINTS][3]; /* per BVH frame, announced joints */
	uint64_t datagrams, announce_requests;
	int nanchors; /* announced with every Announce (distance streams) */
	float anchors[RTW_MAX_ANCHORS][3];
} rdt_sender;

int rdt_sender_open(rdt_sender *s, const char *bvh, const char *stream, int port);
void rdt_sender_close(rdt_sender *s);
/* Turn the take into a Z-up one: every offset and position (x, y, z) of
 * the Y-up file becomes (x, -z, y), announced as UP_Z. */
void rdt_sender_to_zup(rdt_sender *s);
int rdt_sender_announce(rdt_sender *s);
/* Encode frame f (of the BVH) with sequence seq into datagrams: calls
 * emit for each part (or sends them when emit is NULL). */
int rdt_sender_frame(rdt_sender *s, int f, uint64_t seq, int64_t capture_ns, rtw_emit_fn emit,
		     void *ctx);
int rdt_sender_send_raw(rdt_sender *s, const void *buf, size_t len);

/* A lossy network between a sender and the daemon, as an emit callback for
 * rdt_sender_frame / _distances / _suit (ctx: an rdt_faulty with s and
 * seed set): of the datagrams, 10% dropped, 10% duplicated, 10% held back
 * behind the next one. A datagram still held at the end is in held. */
typedef struct rdt_faulty {
	rdt_sender *s;
	unsigned seed;
	uint8_t held[RTW_MAX_DATAGRAM];
	size_t held_len;
	int dropped, duplicated, reordered, sent;
} rdt_faulty;
int rdt_emit_faulty(void *ctx, const uint8_t *dg, size_t len);
/* The tests' reproducible random numbers: 0..99 from the LCG state x. */
unsigned rdt_rnd100(unsigned *x);
/* A distance frame of n pairs (node ids as announced: joint indices, or
 * RTW_ANCHOR_NODE + k for anchor k in b), split by pair range; parts as
 * rdt_sender_frame. */
int rdt_sender_distances(rdt_sender *s, uint64_t seq, int64_t capture_ns, const uint32_t *a,
                         const uint32_t *b, const float *d, const float *c, int n, rtw_emit_fn emit,
                         void *ctx);
/* What suit u measures on BVH frame f (rt_suit_measure: noise sigma in
 * skeleton units, dropout), sent as distance frame seq. The suit is laid
 * out on the BVH skeleton, whose joints are the first announced ones; its
 * anchors must be the announced ones (rdt_sender_suit_anchors). */
int rdt_sender_suit(rdt_sender *s, const rt_suit *u, int f, double sigma, double dropout,
                    rt_suit_rng *g, uint64_t seq, rtw_emit_fn emit, void *ctx);
/* Announce the suit's anchors from now on (and announce now). */
int rdt_sender_suit_anchors(rdt_sender *s, const rt_suit *u); /* (in the stream's axes) */
/* Read what the daemon sent the sender (AnnounceRequests: re-announce). */
int rdt_sender_poll(rdt_sender *s);

/* -------------------------------------------------------- subscriber */

typedef struct rdt_target {
	int have;
	uint32_t hash;
	int njoints;
	char names[RTW_MAX_JOINTS][RTW_MAX_NAME + 1];
	int parents[RTW_MAX_JOINTS];
	float offsets[RTW_MAX_JOINTS][3];
	char rot[RTW_MAX_JOINTS][4];
	unsigned char haspos[RTW_MAX_JOINTS];
	unsigned char has_end[RTW_MAX_JOINTS];
	float end_offsets[RTW_MAX_JOINTS][3];
	int units, up;
} rdt_target;

typedef struct rdt_sstream {
	char name[RTW_MAX_NAME + 1];
	rtw_asm pose, tgt;
	rdt_target target;
	int targets; /* complete TargetSkeletons received */
	uint64_t session;
	long poses;
	int64_t lat_sum_ns; /* publish -> here */
	/* by sequence (< RDT_MAX_FRAMES) of the current session */
	unsigned char got[RDT_MAX_FRAMES];
	float pos[RDT_MAX_FRAMES][RTW_MAX_JOINTS][3];
	float rot[RDT_MAX_FRAMES][RTW_MAX_JOINTS][4];
	float root[RDT_MAX_FRAMES][3];
	unsigned iters[RDT_MAX_FRAMES];
	unsigned char dl[RDT_MAX_FRAMES];
	float stress[RDT_MAX_FRAMES];
	int njoints;
	uint64_t sessions_seen;
	int64_t first_pose_ns, last_pose_ns;
	int deadline_hits;
} rdt_sstream;

typedef struct rdt_sub {
	int fd;
	struct sockaddr_in to;
	uint64_t cookie;
	unsigned content;
	int nnames;
	const char *names[8];
	int64_t last_hb_ns;
	int verified;
	long cookies, errors, other, datagrams, invalid;
	int last_error;
	int nstreams;
	rdt_sstream *st[RDT_MAX_STREAMS];
	rtw_arena *arena;
	int heartbeat; /* 0: never heartbeat (a subscriber that vanishes) */
	int echo;      /* 0: never echo the cookie */
	size_t last_cookie_len;
	size_t last_request_len;
} rdt_sub;

/* Open and send the first Subscribe (cookie 0). */
int rdt_sub_open(rdt_sub *u, int port, const char *const *streams, int n, unsigned content);
void rdt_sub_close(rdt_sub *u, int unsubscribe);
/* Receive for up to ms milliseconds: echo cookies, heartbeat once a
 * second, reassemble. Returns datagrams handled. */
int rdt_sub_pump(rdt_sub *u, int ms);
rdt_sstream *rdt_sub_stream(rdt_sub *u, const char *name);
/* Send a Subscribe now (with the current cookie). */
int rdt_sub_subscribe(rdt_sub *u, int resend_targets);

/* ----------------------------------------------------------- offline */

typedef struct rdt_offline {
	rt_bvh bvh;
	rt_skeleton tgt;
	rt_rig rig;
	int nframes;
	double height; /* body size of the target (rig height_tgt) */
	double (*pos)[RT_MAX_JOINTS][3]; /* FK of every output frame */
} rdt_offline;

/* Retarget the take onto its own skeleton with the scales (NULL-terminated),
 * as `retarget SRC --scale ... --budget-ms 0` does (no wall-clock deadline:
 * the comparison is of what is computed; the daemon under test runs with a
 * generous budget for the same reason). */
int rdt_offline_run(rdt_offline *o, const char *bvh, const char *const *scales);
/* The same on a take made of the given frames only, in that order (what
 * the daemon saw when it kept only the newest of frames arriving faster
 * than it solves): output frame i is source frame frames[i]. */
int rdt_offline_run_frames(rdt_offline *o, const char *bvh, const char *const *scales,
			   const int *frames, int n);
void rdt_offline_free(rdt_offline *o);
/* Max joint distance between offline frame f and a received pose (same
 * joint order), relative to the body height. */
double rdt_offline_err(const rdt_offline *o, int f, const float (*pos)[3], int njoints);

#endif
