/* libretarget-client: stream joint positions (or measured distances) to
 * retargetd, and subscribe to the retargeted poses it publishes.
 *
 * The protocol is proto/PROTOCOL.md; this library does all of it: random
 * session ids, announcements (periodic and on request), splitting frames
 * that do not fit one datagram, the subscriber's cookie echo, heartbeats
 * and reassembly of poses and target skeletons.
 *
 * Conventions (as in libretarget): functions return 0 (or a count) on
 * success and a negative rtc_status on failure, and fill a caller-owned
 * rtc_err (may be NULL) with a one-line message naming what was wrong. No
 * globals: every object is independent; use one object from one thread at
 * a time. Memory is allocated at open and when a subscriber first sees a
 * stream (up to RTC_MAX_STREAMS of them), never per frame.
 *
 * Link with `pkg-config --cflags --libs libretarget-client`.
 */
#ifndef RTC_H
#define RTC_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#if defined(RTC_BUILDING_SHARED)
#define RTC_API __attribute__((visibility("default")))
#else
#define RTC_API
#endif

#define RTC_DEFAULT_HOST "127.0.0.1"
#define RTC_DEFAULT_PORT 7650
#define RTC_MAX_JOINTS 128 /* per stream, End Site joints included */
#define RTC_MAX_NAME 63	   /* stream and joint names, bytes */
#define RTC_MAX_STREAMS 256 /* streams one subscriber tracks at a time */
#define RTC_ERR_LEN 256

/* Use the current CLOCK_MONOTONIC as a frame's capture time. */
#define RTC_NOW INT64_MIN

typedef enum rtc_status {
	RTC_OK = 0,
	RTC_ERR_INVALID = -1, /* invalid argument (NaN, bad skeleton, bad name) */
	RTC_ERR_RESOLVE = -2, /* host name or port could not be resolved */
	RTC_ERR_SOCKET = -3,  /* socket, bind or connect failed */
	RTC_ERR_SEND = -4,    /* sending failed */
	RTC_ERR_RECV = -5,    /* receiving failed */
	RTC_ERR_LIMIT = -6,   /* over a protocol limit (joints, name length) */
	RTC_ERR_NOMEM = -7,   /* allocation failed (open only) */
} rtc_status;

/* A caller-owned error message. */
typedef struct rtc_err {
	char msg[RTC_ERR_LEN];
} rtc_err;

/* Short name of a status code ("RTC_ERR_SOCKET"). Never NULL. */
RTC_API const char *rtc_status_name(int code);

/* Values as in retarget.proto. */
typedef enum rtc_units {
	RTC_UNITS_METRES = 0,
	RTC_UNITS_CENTIMETRES = 1,
	RTC_UNITS_MILLIMETRES = 2,
	RTC_UNITS_INCHES = 3,
	RTC_UNITS_CMU = 4, /* CMU ASF units: 0.056444 m */
} rtc_units;

typedef enum rtc_up {
	RTC_UP_Y = 0,
	RTC_UP_Z = 1,
} rtc_up;

/* What a subscriber wants in its poses (bits; 0 means both). */
#define RTC_CONTENT_ROTATIONS 1u
#define RTC_CONTENT_POSITIONS 2u

/* Metres per unit (1 for metres, 0.056444 for CMU units), or 0. */
RTC_API double rtc_units_metres(rtc_units u);
/* "m", "cm", "mm", "in", "cmu"; NULL for an unknown value. */
RTC_API const char *rtc_units_name(rtc_units u);
/* Parse a unit name (m, metres, cm, mm, in, inches, cmu). 0 or -1. */
RTC_API int rtc_units_parse(const char *s, rtc_units *u);

/* Parse "HOST:PORT", "HOST", ":PORT", "PORT" or "[V6ADDR]:PORT" into host
 * (hostlen bytes) and *port; missing parts keep what host / *port hold on
 * entry (the defaults). */
RTC_API int rtc_parse_hostport(const char *s, char *host, size_t hostlen, int *port,
			       rtc_err *err);

/* CLOCK_MONOTONIC in nanoseconds (the clock of capture_ns, receive_ns and
 * publish_ns on one host). */
RTC_API int64_t rtc_now_ns(void);

/* ================================================================ sender */

/* A skeleton to announce. Joints in tree order: joint 0 is the root
 * (parent -1), every other parent has a smaller index. Offsets from the
 * parent, in `units` and the `up` axes. End Sites are joints named
 * "<parent>_end" (PROTOCOL.md "End Sites"). */
typedef struct rtc_skeleton {
	int njoints; /* 1 .. RTC_MAX_JOINTS */
	const char *const *names;
	const int *parents;
	const float (*offsets)[3];
	rtc_units units;
	rtc_up up;
	double frame_time; /* seconds per frame of the source, 0 if unknown */
	/* Optional channel layout (both NULL, or both set): per joint the
	 * rotation order ("ZXY", up to 3 distinct letters of XYZ) and whether
	 * it has position channels. */
	const char *const *rotation_order;
	const unsigned char *has_position;
} rtc_skeleton;

typedef struct rtc_sender rtc_sender;

typedef struct rtc_sender_stats {
	uint64_t frames;	    /* frames sent */
	uint64_t datagrams;	    /* datagrams sent (frames and announcements) */
	uint64_t announces;	    /* announcements sent */
	uint64_t announce_requests; /* AnnounceRequests received for our stream */
	uint64_t refused;	    /* sends refused: no daemon listening */
	uint64_t dropped;	    /* received datagrams ignored (invalid, other) */
} rtc_sender_stats;

/* Open a UDP socket to host:port (host NULL: RTC_DEFAULT_HOST; port 0:
 * RTC_DEFAULT_PORT), pick a random session id and announce skeleton sk as
 * stream `stream`. The skeleton is copied. */
RTC_API int rtc_sender_open(rtc_sender **out, const char *host, int port, const char *stream,
			    const rtc_skeleton *sk, rtc_err *err);
RTC_API void rtc_sender_close(rtc_sender *s);

/* The socket, for poll(): readable when the daemon sent something (an
 * AnnounceRequest); call rtc_sender_poll(s, 0, ...) then. */
RTC_API int rtc_sender_fd(const rtc_sender *s);
RTC_API uint64_t rtc_sender_session(const rtc_sender *s);
RTC_API uint32_t rtc_sender_skeleton_hash(const rtc_sender *s);
RTC_API int rtc_sender_njoints(const rtc_sender *s);
/* The sequence number the next frame gets. */
RTC_API uint64_t rtc_sender_next_sequence(const rtc_sender *s);

/* Re-announce every `seconds` (default 2; 0 disables the periodic repeat;
 * requests are still answered). */
RTC_API void rtc_sender_set_announce_interval(rtc_sender *s, double seconds);

/* Announce now. */
RTC_API int rtc_sender_announce(rtc_sender *s, rtc_err *err);

/* Send one frame: pos holds njoints global joint positions (x, y, z) in the
 * skeleton's units and axes. The frame gets the next sequence number
 * (the first is 0) and capture time capture_ns (RTC_NOW: CLOCK_MONOTONIC
 * now). Before sending, pending AnnounceRequests are answered and a due
 * periodic announcement is sent. A frame with a NaN or Inf is refused
 * (RTC_ERR_INVALID) and uses no sequence number. "No daemon listening" is
 * not an error (counted in stats.refused): a daemon started later gets the
 * stream from the next announcement. */
RTC_API int rtc_sender_send(rtc_sender *s, const float (*pos)[3], int64_t capture_ns,
			    rtc_err *err);

/* Wait up to timeout_ms (0: do not wait, -1: until something arrives) for
 * datagrams from the daemon and handle them (answer AnnounceRequests), and
 * send a due periodic announcement. Returns the number of AnnounceRequests
 * answered, or a negative rtc_status. A signal ends the wait early. */
RTC_API int rtc_sender_poll(rtc_sender *s, int timeout_ms, rtc_err *err);

/* Start a new session (as a restarted sender would): new random session
 * id, sequence back to 0, announce. */
RTC_API int rtc_sender_new_session(rtc_sender *s, rtc_err *err);

RTC_API void rtc_sender_get_stats(const rtc_sender *s, rtc_sender_stats *st);

/* ------------------------------------------------------ distance streams
 *
 * A sensor suit measures distances between nodes on the body (and to room
 * anchors) instead of positions (PROTOCOL.md "Distance streams"). The
 * stream is announced with its wearer's skeleton exactly as a position
 * stream; a session sends one kind of frame only (the daemon keeps the
 * first kind it accepts). */

#define RTC_MAX_ANCHORS    16
#define RTC_ANCHOR_NODE(k) (1000u + (unsigned)(k)) /* node id of anchor k */
#define RTC_MAX_DIST_PAIRS 4096                    /* pairs in one frame */

/* One measured distance: nodes a and b are joint indices of the announced
 * skeleton (joints the daemon takes as End Sites excluded); b may be an
 * anchor, RTC_ANCHOR_NODE(k). */
typedef struct rtc_distance {
	unsigned a, b;
	float d;          /* skeleton units, >= 0 */
	float confidence; /* 0 .. 1 (0: not measured) */
} rtc_distance;

/* Room anchors (x, y, z each, in the skeleton's units and up axis; at most
 * RTC_MAX_ANCHORS; n = 0: none). They go into every announcement from now
 * on, and one is sent at once. */
RTC_API int rtc_sender_set_anchors(rtc_sender *s, int n, const float (*xyz)[3], rtc_err *err);

/* Send one frame of n measured distances (0 is a frame in which nothing
 * was measured), split by pair range into as many datagrams as needed.
 * The frame takes the next sequence number, as rtc_sender_send does; the
 * same announcements and requests are handled before it. A node out of
 * range (a joint index past the skeleton, an anchor not set, a == b), a
 * negative or non-finite distance or a confidence outside [0, 1] refuses
 * the frame (RTC_ERR_INVALID, no sequence number used); more than
 * RTC_MAX_DIST_PAIRS: RTC_ERR_LIMIT. */
RTC_API int rtc_sender_send_distances(rtc_sender *s, const rtc_distance *m, int n,
                                      int64_t capture_ns, rtc_err *err);

/* ============================================================ subscriber */

typedef struct rtc_solver {
	unsigned iterations;
	float stress;	  /* objective at the solution */
	float solve_us;	  /* solver time */
	int deadline_hit; /* the budget ran out: best iterate used */
	unsigned flips_repaired;
	int converged;
} rtc_solver;

/* The target skeleton of a stream (what its poses' rotations apply to),
 * in the stream's announced units and axes. */
typedef struct rtc_target {
	char stream[RTC_MAX_NAME + 1];
	uint32_t skeleton_hash;
	rtc_units units;
	rtc_up up;
	double frame_time; /* seconds per frame of the source, 0 if unknown */
	int njoints;
	char names[RTC_MAX_JOINTS][RTC_MAX_NAME + 1];
	int parents[RTC_MAX_JOINTS];
	float offsets[RTC_MAX_JOINTS][3];
	char rotation_order[RTC_MAX_JOINTS][4]; /* "ZXY": BVH channel order */
	unsigned char has_position[RTC_MAX_JOINTS];
	unsigned char has_end[RTC_MAX_JOINTS];	/* End Site and its offset */
	float end_offsets[RTC_MAX_JOINTS][3];
} rtc_target;

/* One complete retargeted pose. Pointers are valid until the next call on
 * the subscriber. */
typedef struct rtc_pose {
	const char *stream;
	uint64_t session;  /* the source sender's session */
	uint64_t sequence; /* the source frame's sequence */
	uint32_t skeleton_hash;
	int64_t capture_ns; /* source clock, as the sender sent it */
	int64_t receive_ns; /* daemon host CLOCK_MONOTONIC: frame received */
	int64_t publish_ns; /* daemon host CLOCK_MONOTONIC: pose sent */
	int64_t local_ns;   /* CLOCK_MONOTONIC here: the pose became complete */
	int njoints;
	int parts;
	float root[3];
	const float (*rotations)[4]; /* local, w x y z per joint; NULL if not asked */
	const float (*positions)[3]; /* global, per joint; NULL if not asked */
	rtc_solver solver;
	/* the stream's target skeleton when its hash matches, else NULL (the
	 * library has asked the daemon to send it again) */
	const rtc_target *target;
} rtc_pose;

typedef enum rtc_event_type {
	RTC_EV_NONE = 0,
	RTC_EV_POSE = 1,   /* a complete pose: ev.pose */
	RTC_EV_TARGET = 2, /* a stream's target skeleton (new or changed) */
	RTC_EV_ERROR = 3,  /* the daemon sent an Error: ev.error_code, message */
	RTC_EV_COOKIE = 4, /* a cookie arrived and was echoed */
} rtc_event_type;

/* Error codes as in retarget.proto (Error.Code). */
#define RTC_DAEMON_BAD_VERSION 1
#define RTC_DAEMON_MALFORMED 2
#define RTC_DAEMON_TOO_MANY_SUBSCRIBERS 3
#define RTC_DAEMON_UNKNOWN_STREAM 4

typedef struct rtc_event {
	rtc_event_type type;
	const rtc_pose *pose;
	const rtc_target *target;
	int error_code;
	const char *error_message;
} rtc_event;

typedef struct rtc_subscriber rtc_subscriber;

typedef struct rtc_subscriber_stats {
	uint64_t poses;		/* complete poses returned */
	uint64_t targets;	/* complete target skeletons */
	uint64_t cookies;	/* Cookie packets received (and echoed) */
	uint64_t subscribes;	/* Subscribe datagrams sent */
	uint64_t errors;	/* Error packets received */
	uint64_t lost;		/* poses missing from sequence gaps */
	uint64_t late;		/* parts of older poses: dropped */
	uint64_t duplicates;	/* parts already received: dropped */
	uint64_t incomplete;	/* poses abandoned with parts missing */
	uint64_t invalid;	/* datagrams that failed validation */
	uint64_t refused;	/* "no daemon listening" notices */
} rtc_subscriber_stats;

/* Open a UDP socket to host:port and subscribe to streams (nstreams names;
 * 0: all streams) with content bits (0: rotations and positions). The
 * first Subscribe is sent at once; the cookie, heartbeats and re-subscribing
 * after a daemon restart are handled inside rtc_subscriber_next. */
RTC_API int rtc_subscriber_open(rtc_subscriber **out, const char *host, int port,
				const char *const *streams, int nstreams, unsigned content,
				rtc_err *err);
/* Unsubscribe (if subscribed) and close. */
RTC_API void rtc_subscriber_close(rtc_subscriber *s);

/* The socket, for poll() in the caller's own loop: call
 * rtc_subscriber_next(s, 0, ...) when it is readable, and at the latest
 * after rtc_subscriber_timeout(s) milliseconds. */
RTC_API int rtc_subscriber_fd(const rtc_subscriber *s);
RTC_API int rtc_subscriber_timeout(const rtc_subscriber *s);

/* Run the subscriber for up to timeout_ms (0: only what is already
 * there, -1: until an event) and return 1 with the next event in *ev, 0 if
 * none came in time (or a signal interrupted the wait), or a negative
 * rtc_status. Heartbeats and cookie echoes are sent from here, so call it
 * regularly (at least every heartbeat / 3, 1 s by default). */
RTC_API int rtc_subscriber_next(rtc_subscriber *s, int timeout_ms, rtc_event *ev, rtc_err *err);

/* 1 once a cookie has been received and echoed. */
RTC_API int rtc_subscriber_verified(const rtc_subscriber *s);
/* The heartbeat the daemon asked for (ms; RTW default until a cookie). */
RTC_API int rtc_subscriber_heartbeat_ms(const rtc_subscriber *s);
/* The target skeleton of a stream, if complete, else NULL. */
RTC_API const rtc_target *rtc_subscriber_target(const rtc_subscriber *s, const char *stream);
RTC_API void rtc_subscriber_get_stats(const rtc_subscriber *s, rtc_subscriber_stats *st);

#ifdef __cplusplus
}
#endif

#endif
