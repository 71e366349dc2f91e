/* retargetd: the daemon's state and the modules that work on it.
 *
 *   rd_net.c      the UDP socket: batched receive (recvmmsg), per-source
 *                 token buckets, dispatch by message kind, batched send
 *   rd_stream.c   streams: announcements, frames of positions and of
 *                 distances (reassembly, sequence checks, the one-slot
 *                 mailbox), solving, retiring; streams fed from inside the
 *                 daemon (rd_stream_local: sensor devices)
 *   rd_sub.c      subscribers: cookies, subscriptions, publishing poses
 *                 and target skeletons
 *   rd_control.c  the control socket and `retargetctl status`
 *   rd_device.c   sensor devices (USB/HID, proto/HID.md) feeding local
 *                 streams: rd_device.h
 *   rd_daemon.c   start, reload (SIGHUP), housekeeping, stop
 *
 * Single-threaded: one event loop (rd_loop.c) runs everything, so nothing
 * is locked, and a solve can never be interrupted by, or wait for, another
 * part of the daemon. Per loop wakeup the socket is drained (recvmmsg
 * batches of RD_BATCH, up to RD_DRAIN_BATCHES of them) and then the newest
 * pending frame of each stream is solved, oldest first
 * (rd_streams_solve_pending): however fast frames come in, a stream costs
 * at most one solve per wakeup, and a stream whose frames come faster than
 * they are solved drops the older ones (counted "overrun") instead of
 * queueing them — in the daemon or in the kernel's socket buffer.
 *
 * Memory: everything a frame touches is allocated when its stream is
 * announced (or at start); the receive, solve and publish path allocates
 * nothing.
 */
#ifndef RD_DAEMON_H
#define RD_DAEMON_H

#include <netinet/in.h>
#include <stdint.h>
#include <sys/socket.h>

#include "rd_config.h"
#include "rd_cookie.h"
#include "rd_device.h"
#include "rd_hist.h"
#include "rd_log.h"
#include "rd_loop.h"
#include "rd_profile.h"
#include "rt_retarget.h"
#include "rt_wire.h"

#define RD_BATCH 64	      /* datagrams per recvmmsg / sendmmsg */
#define RD_RECV_BUF 2048      /* > RTW_MAX_DATAGRAM: oversize is detected */
#define RD_POSE_PARTS 8	      /* a pose of 128 joints needs 3 */
#define RD_TGT_PARTS 24	      /* a target skeleton of 128 long names ~ 12 */
#define RD_ANNOUNCE_POOL 8    /* announcements of streams not yet known */
#define RD_SOURCES 1024	      /* token buckets, by source address */
#define RD_AREQ_SLOTS 256     /* AnnounceRequest de-duplication */
#define RD_AREQ_GAP_MS 250    /* at most one AnnounceRequest per stream and source */
#define RD_OLD_SESSIONS 4     /* retired sender sessions remembered */
#define RD_CTL_MAX 8	      /* concurrent control connections */
#define RD_TICK_MS 100	      /* housekeeping period */

/* Why a frame of a known stream was dropped (counted per stream). */
typedef enum rd_drop {
	RD_DROP_LATE = 0,      /* older than the newest frame accepted (reordered, late) */
	RD_DROP_DUPLICATE,     /* that sequence (or that part) was already accepted */
	RD_DROP_INCOMPLETE,    /* a split frame overtaken before all its parts came */
	RD_DROP_OVERRUN,       /* replaced in the mailbox by a newer frame before solved */
	RD_DROP_STALE_SESSION, /* from a sender session that was replaced */
	RD_DROP_JOINTS,	       /* joint count differs from the announcement */
	RD_DROP_NOT_ANNOUNCED, /* another session or skeleton hash than announced */
	RD_DROP_NO_RIG,	       /* the stream could not be paired with its profile */
	RD_DROP_SOLVE,	       /* the solver refused the frame */
	RD_DROP_INPUT,	       /* positions to a distance stream or distances to a
				* position stream (the first frame of a session decides) */
	RD_DROP_PARTS,	       /* a distance part whose part count is not its frame's */
	RD_DROP_DIST_NODE,     /* a distance pair naming no wearer joint: past the
				* announced joints, or an End Site joint */
	RD_DROP_DIST_REFUSED,  /* the retargeter refused a batch of distances (an
				* anchor not announced, ...: rt_retarget_dist_update) */
	RD_DROP_COUNT_
} rd_drop;

/* What a stream's frames carry (PROTOCOL.md "Distance streams"). */
typedef enum rd_input {
	RD_INPUT_NONE = 0,	/* no frame accepted in this session yet */
	RD_INPUT_POSITIONS = 1, /* Frame: joint positions */
	RD_INPUT_DISTANCES = 2, /* DistanceFrame (or a local source): distances */
} rd_input;

/* Why a datagram was dropped before (or without) reaching a stream; the
 * first RTW_REJ_COUNT_ are rtw_decode's reasons. */
typedef enum rd_bad {
	RD_BAD_RATE = RTW_REJ_COUNT_, /* its source is over its token bucket */
	RD_BAD_UNANNOUNCED,	      /* a frame of a stream not announced (yet) */
	RD_BAD_ANNOUNCE,	      /* an announcement that does not add up */
	RD_BAD_STREAMS_FULL,	      /* a new stream past max_streams */
	RD_BAD_UNEXPECTED,	      /* a message the daemon only sends */
	RD_BAD_SUBSCRIBE,	      /* a Subscribe or Unsubscribe that was refused */
	RD_BAD_COUNT_
} rd_bad;

const char *rd_drop_name(rd_drop r);
const char *rd_bad_name(int r);
/* "none", "positions", "distances" */
const char *rd_input_name(int input);

typedef struct rd_stream {
	int idx;
	uint64_t gen; /* unique per stream incarnation and target (see tgt_gen) */
	char name[RTW_MAX_NAME + 1];
	uint32_t name_hash;
	int64_t created_ns, last_rx_ns;
	struct sockaddr_storage peer; /* where its frames come from */
	socklen_t peerlen;

	/* the announcement */
	uint64_t session;
	uint64_t old_sessions[RD_OLD_SESSIONS];
	int nold;
	uint32_t src_hash;
	int units, up;
	float frame_time;
	float rate_frame_time; /* a local device's, from its rate_hz (0: none) */
	int has_layout; /* the sender told its channel layout */
	int up_z;	/* announced Z up: converted to Y up inside */
	int ann_njoints; /* joints announced, End Site joints included */
	/* announced joint a is skeleton joint ann_joint[a], or (-1) the End
	 * Site of skeleton joint ann_end[a] (PROTOCOL.md "End Sites") */
	int ann_joint[RTW_MAX_JOINTS];
	int ann_end[RTW_MAX_JOINTS];
	rt_skeleton src; /* Y up */
	rtw_asm ann;

	/* the profile and rig */
	char profile[RD_NAME_LEN];
	uint64_t profile_fp;
	int solver_paper; /* the rig was built with the paper's solver */
	int rigged;
	char rig_error[RT_ERR_LEN];
	rt_rig rig;
	rt_retargeter rt;
	double *tgt_frame;
	uint64_t tgt_gen;  /* bumped whenever the target skeleton is rebuilt */
	uint32_t tgt_hash; /* rtw_skeleton_hash of the target */
	int tgt_parts;	   /* the TargetSkeleton, encoded once */
	size_t tgt_len[RD_TGT_PARTS];
	uint8_t (*tgt_dgram)[RTW_MAX_DATAGRAM];

	/* frames */
	rtw_asm fasm;
	int64_t fasm_rx_ns; /* receive time of the first part in fasm */
	int have_seq;
	uint64_t last_seq;
	int pending; /* the mailbox */
	uint64_t p_seq;
	int64_t p_capture_ns, p_rx_ns;
	float p_pos[RTW_MAX_JOINTS][3];
	double in_pos[RTW_MAX_JOINTS][3]; /* solve input (Y up) */
	double in_end[RTW_MAX_JOINTS][3];
	int input; /* rd_input of this session: its first accepted frame's */

	/* fed from inside the daemon (rd_stream_local), not over UDP; attached:
	 * its source is connected (the stream is then not retired) */
	int local, attached;
	/* room anchors, as announced (the stream's units and axes) */
	int nanchors;
	double anchors[RTW_MAX_ANCHORS][3];
	/* distance frames: the frame in progress, or the last one. Parts
	 * are independent: each is taken in when it arrives; the frame goes
	 * to the mailbox once all parts are in or a newer frame begins. */
	int d_valid, d_open;
	uint64_t d_seq;
	uint32_t d_parts; /* 0: a local source (complete at end_of_frame) */
	uint64_t d_have;  /* parts received, a bit each */
	int64_t d_capture_ns;
	int64_t d_clock; /* the retargeter's distance clock: never goes back */
	rt_dist_meas d_buf[RTW_MAX_DIST_PAIRS]; /* one part, in wearer joints */

	/* the last solve's output */
	float out_rot[RTW_MAX_JOINTS * 4];
	float out_pos[RTW_MAX_JOINTS * 3];
	float out_root[3];
	rt_frame_stats last;

	/* counters */
	uint64_t datagrams, frames_in, frames_out, drops[RD_DROP_COUNT_];
	uint64_t deadline_misses, solver_deadline_hits, sessions, lost, announces, rebuilds;
	uint64_t poses_sent;
	uint64_t dist_parts;   /* distance parts (local: batches) taken in */
	uint64_t dist_pairs;   /* measurements taken in */
	uint64_t dist_partial; /* distance frames solved with parts missing */
	uint64_t sources_gone; /* local: its source went away */
	rd_hist solve_hist, latency_hist;
} rd_stream;

typedef struct rd_sub {
	int used;
	struct sockaddr_storage addr;
	socklen_t alen;
	uint64_t cookie;
	uint32_t content; /* RETARGETD__V1__CONTENT__* bits */
	int nstreams;	  /* 0: all */
	char streams[RTW_MAX_SUB_STREAMS][RTW_MAX_NAME + 1];
	int64_t since_ns, last_hb_ns;
	uint64_t poses, datagrams, targets, send_errors, heartbeats;
	int64_t last_error_ns, last_resend_ns;
	uint64_t *sent_gen;  /* [max_streams] tgt_gen of the skeleton last sent */
	uint64_t *match_gen; /* [max_streams] stream gen match[] was computed for */
	uint8_t *match;
} rd_sub;

typedef struct rd_source {
	int used;
	unsigned char key[19]; /* family, port, address */
	double tokens;
	int64_t last_ns;
} rd_source;

typedef struct rd_pending_announce {
	int used;
	char name[RTW_MAX_NAME + 1];
	int64_t last_ns;
	rtw_asm a;
} rd_pending_announce;

typedef struct rd_ctl {
	int fd; /* -1: free */
	int64_t since_ns;
	char in[256];
	size_t nin;
	char *out;
	size_t nout, off;
} rd_ctl;

typedef struct rd_daemon {
	rd_cli cli;
	rd_config cfg;
	rd_profiles profiles;
	rd_loop loop;
	int udp_fd, ctl_fd, tick_fd;
	char listen_name[300]; /* as bound, for logs and status */
	int64_t start_ns;
	int stopping;
	rd_cookie_jar jar;

	/* systemd (libsystemd; all of it is a no-op without NOTIFY_SOCKET) */
	int activated;		 /* the UDP socket came from sd_listen_fds */
	int notify;		 /* NOTIFY_SOCKET was set at start */
	int wd_fd;		 /* watchdog timerfd, -1: no watchdog */
	uint64_t wd_usec;	 /* WatchdogSec as sd_watchdog_enabled gave it */
	uint64_t wd_pings;
	int64_t status_ns;	 /* last STATUS= */

	int max_streams; /* fixed at start: sized arrays depend on it */
	rd_stream **streams;
	int nstreams;
	uint64_t gen_counter;

	rd_sub *subs;
	int sub_cap, nsubs;

	rd_source *sources;
	rd_pending_announce pool[RD_ANNOUNCE_POOL];
	struct {
		uint64_t key;
		int64_t ns;
	} areq[RD_AREQ_SLOTS];

	/* global counters */
	uint64_t datagrams_in, batches, bad[RD_BAD_COUNT_];
	uint64_t cookies_sent, cookies_bad, announce_requests, subs_refused, subs_expired,
		subs_total, subs_left, datagrams_out, send_errors, streams_retired, reloads;
	rd_hist batch_hist; /* datagrams per receive batch */

	/* receive batch */
	struct mmsghdr rmsg[RD_BATCH];
	struct iovec riov[RD_BATCH];
	struct sockaddr_storage raddr[RD_BATCH];
	_Alignas(8) char rcmsg[RD_BATCH][64];
	uint8_t rbuf[RD_BATCH][RD_RECV_BUF];

	/* send batch */
	int nsend;
	struct mmsghdr smsg[RD_BATCH];
	struct iovec siov[RD_BATCH];
	rd_sub *ssub[RD_BATCH]; /* whom each queued datagram is for (counters) */

	/* pose parts of the stream being published, per content (1..3) */
	int pose_n[4];
	size_t pose_len[4][RD_POSE_PARTS];
	uint8_t pose_buf[4][RD_POSE_PARTS][RTW_MAX_DATAGRAM];

	rtw_arena arena;
	rd_ratelimit rl_bad, rl_stream, rl_sub;

	rd_ctl ctl[RD_CTL_MAX];

	rd_devices devices; /* sensor devices (rd_device.c) */
} rd_daemon;

/* ---------------------------------------------------------- rd_daemon.c */
int rd_daemon_init(rd_daemon *d, const rd_cli *cli, rt_err *err);
int rd_daemon_run(rd_daemon *d);
void rd_daemon_free(rd_daemon *d);
/* Re-read the config file and apply it (SIGHUP). */
void rd_daemon_reload(rd_daemon *d);
/* Apply the real-time knobs of the configuration (cpu_affinity,
 * sched_fifo, mlockall; all off by default); returns the number that could
 * not be had, each logged: the daemon runs on without them. */
int rd_daemon_realtime(rd_daemon *d);

/* ------------------------------------------------------------- rd_net.c */
int rd_net_open(rd_daemon *d, rt_err *err);
void rd_net_on_udp(void *ctx, int fd, uint32_t events);
/* Queue one datagram to addr (flushed when the queue is full and by
 * rd_net_flush). sub, if any, gets the counters. */
void rd_net_queue(rd_daemon *d, const struct sockaddr_storage *addr, socklen_t alen,
		  const uint8_t *buf, size_t len, rd_sub *sub);
void rd_net_flush(rd_daemon *d);
/* Encode p and send it now (replies: cookies, errors, requests). Returns
 * the length sent, 0 if it did not fit or failed. max_len: do not send if
 * the encoding is longer (no amplification), 0 for no limit. */
size_t rd_net_reply(rd_daemon *d, const struct sockaddr_storage *addr, socklen_t alen,
		    const rtw_packet *p, size_t max_len);
/* Address as "HOST:PORT" (IPv6 as [HOST]:PORT). */
const char *rd_addr_str(const struct sockaddr_storage *a, socklen_t alen, char *buf,
			size_t cap);
int rd_addr_eq(const struct sockaddr_storage *a, socklen_t al, const struct sockaddr_storage *b,
	       socklen_t bl);

/* ---------------------------------------------------------- rd_stream.c */
int rd_streams_init(rd_daemon *d, rt_err *err);
void rd_streams_free(rd_daemon *d);
void rd_stream_on_announce(rd_daemon *d, const rtw_packet *p, const struct sockaddr_storage *from,
			   socklen_t flen, int64_t rx_ns, size_t dlen);
void rd_stream_on_frame(rd_daemon *d, const rtw_packet *p, const struct sockaddr_storage *from,
			socklen_t flen, int64_t rx_ns, size_t dlen);
void rd_stream_on_distances(rd_daemon *d, const rtw_packet *p,
			    const struct sockaddr_storage *from, socklen_t flen, int64_t rx_ns,
			    size_t dlen);
/* Solve the newest pending frame of every stream and publish it. */
void rd_streams_solve_pending(rd_daemon *d);
/* Retire streams silent for stream_timeout_ms. */
void rd_streams_tick(rd_daemon *d, int64_t now);
/* After a reload: rebuild the rig of every stream whose profile changed. */
void rd_streams_reprofile(rd_daemon *d);
rd_stream *rd_stream_find(rd_daemon *d, const char *name);

/* Streams fed from inside the daemon: a sensor device (rd_device*.c)
 * instead of a UDP sender. The stream is the same as a UDP one from there
 * on: profile by name, rig, solving, subscribers, counters, and the same
 * code takes the distances in. The pointer returned stays valid until
 * rd_stream_local_gone (or rd_daemon_free): while its source is attached
 * the stream is never retired, as a UDP stream whose sender keeps
 * announcing is not (libretarget-client re-announces every 2 s, idle or
 * not); after rd_stream_local_gone it is retired by the usual rule
 * (stream_timeout_ms without input, counted from then). A UDP Announce
 * cannot take the name of an attached local stream (dropped, counted
 * bad_announce); rd_stream_local takes over a UDP stream of that name
 * (the latest announcement wins, as between UDP senders). */

/* Create or re-announce a stream fed from inside the daemon (no UDP
 * peer); wearer in its own units/axes like an Announce (units: a
 * Retargetd__V1__Units value, up_z: Z up; End Sites as the skeleton's
 * has_end), profile chosen as for UDP streams by name; anchors in the
 * wearer's units and axes. The same session and skeleton again is a
 * repeat (only the anchors are updated); another session or skeleton
 * resets the stream as an Announce does. NULL with err on a bad argument
 * (name, skeleton, units, anchors) or a full stream table; a stream whose
 * wearer cannot be paired with its profile is returned unrigged, in the
 * error state a UDP stream gets (rig_error; its distances are refused). */
rd_stream *rd_stream_local(rd_daemon *d, const char *name, uint64_t session,
			   const rt_skeleton *wearer, int units, int up_z, int nanchors,
			   const double (*anchors)[3], rt_err *err);
/* Distances of frame seq (joint indices of the wearer skeleton as given;
 * b may be RT_ANCHOR_NODE(k); distances in the wearer's units) measured at
 * capture_ns (the source's clock) and received at rx_ns (CLOCK_MONOTONIC):
 * the same path as a UDP DistanceFrame part. Several calls may make one
 * frame (the same seq); end_of_frame = 1 on the last one hands the frame to
 * the solver, as does the first call of a newer seq. Returns 0, or
 * RT_ERR_INVALID / RT_ERR_LIMIT with err when the batch was dropped:
 * counted by reason (no rig, late, other input, more than
 * RTW_MAX_DIST_PAIRS, refused by the retargeter), or not at all when s has
 * no local source attached (gone, or a UDP sender's now). */
int rd_stream_local_distances(rd_daemon *d, rd_stream *s, uint64_t seq, int64_t capture_ns,
			      int64_t rx_ns, const rt_dist_meas *m, int n, int end_of_frame,
			      rt_err *err);
/* The source went away: counted, stream kept for its subscribers until
 * the usual retirement. */
void rd_stream_local_gone(rd_daemon *d, rd_stream *s);

/* ------------------------------------------------------------- rd_sub.c */
int rd_subs_init(rd_daemon *d, rt_err *err);
void rd_subs_free(rd_daemon *d);
/* Resize the table after a reload changed max_subscribers. */
void rd_subs_resize(rd_daemon *d);
void rd_sub_on_subscribe(rd_daemon *d, const rtw_packet *p, const struct sockaddr_storage *from,
			 socklen_t flen, size_t dlen);
void rd_sub_on_unsubscribe(rd_daemon *d, const rtw_packet *p, const struct sockaddr_storage *from,
			   socklen_t flen);
void rd_subs_tick(rd_daemon *d, int64_t now);
/* Publish stream s's last solve to its subscribers. */
void rd_subs_publish(rd_daemon *d, rd_stream *s, uint64_t seq, int64_t capture_ns, int64_t rx_ns);
/* Stream s got a new target skeleton (or was created / retired): send
 * the new skeleton to its subscribers now. */
void rd_subs_stream_changed(rd_daemon *d, rd_stream *s);
/* A datagram from `from` failed validation: if it is a subscriber, tell
 * it (Error MALFORMED, at most once a second). */
void rd_sub_on_bad(rd_daemon *d, const struct sockaddr_storage *from, socklen_t flen, int reason);
/* 1 if subscriber u gets stream s. */
int rd_sub_wants(rd_sub *u, const rd_stream *s);

/* --------------------------------------------------------- rd_control.c */
int rd_control_open(rd_daemon *d, rt_err *err);
void rd_control_close(rd_daemon *d);
void rd_control_tick(rd_daemon *d, int64_t now);
/* The status report ("status") or the flat counters ("counters"), into a
 * malloc'd string (control path only). */
char *rd_status_text(rd_daemon *d, int counters);

#endif
