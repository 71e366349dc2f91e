/* retargetd wire helpers, shared by the daemon and libretarget-client.
 *
 * One UDP datagram = one serialized retargetd.v1.Packet (retarget.proto),
 * at most RTW_MAX_DATAGRAM bytes. Decoding never touches the heap: packets
 * are unpacked into a caller-owned arena through protobuf-c's allocator
 * hook, so a hostile datagram costs at most one arena. Messages that do not
 * fit one datagram are split by joint range (PROTOCOL.md "Splitting"):
 * rtw_split_* build the parts, rtw_asm_* reassemble them.
 */
#ifndef RT_WIRE_H
#define RT_WIRE_H

#include <stddef.h>
#include <stdint.h>

#include "retarget.pb-c.h"

#define RTW_VERSION 1
#define RTW_MAX_DATAGRAM 1472   /* IPv4 UDP payload in a 1500-byte MTU */
#define RTW_DEFAULT_PORT 7650   /* senders and subscribers, UDP */
#define RTW_MAX_JOINTS 128      /* per stream (RT_MAX_JOINTS) */
#define RTW_MAX_NAME 63         /* stream and joint names, bytes */
#define RTW_ARENA_BYTES (96 * 1024)
#define RTW_SUBSCRIBE_MIN 64    /* a Subscribe datagram is at least this */
#define RTW_MAX_SUB_STREAMS 32  /* stream names in one Subscribe */
#define RTW_HEARTBEAT_MS 3000   /* default subscription expiry */
/* Distance streams (PROTOCOL.md "Distance streams") */
#define RTW_MAX_ANCHORS    16   /* room anchors per stream (RT_MAX_ANCHORS) */
#define RTW_ANCHOR_NODE    1000 /* node id of anchor k: RTW_ANCHOR_NODE + k */
#define RTW_MAX_DIST_PARTS 64   /* parts of one DistanceFrame */
#define RTW_MAX_DIST_PAIRS 4096 /* pairs of one DistanceFrame, all parts */

typedef Retargetd__V1__Packet rtw_packet;

/* Bump allocator for protobuf-c unpacking. */
typedef struct rtw_arena {
	size_t used;
	int exhausted;
	_Alignas(16) unsigned char buf[RTW_ARENA_BYTES];
} rtw_arena;

/* Why a datagram was refused; names for counters and logs. */
typedef enum rtw_reject {
	RTW_OK = 0,
	RTW_REJ_SIZE,      /* empty or larger than RTW_MAX_DATAGRAM, or a
			    * Subscribe shorter than RTW_SUBSCRIBE_MIN */
	RTW_REJ_MALFORMED, /* not a Packet (protobuf-c refused it, or arena) */
	RTW_REJ_VERSION,   /* version != RTW_VERSION */
	RTW_REJ_EMPTY,     /* no body */
	RTW_REJ_NONFINITE, /* NaN or Inf in a float */
	RTW_REJ_RANGE,     /* counts / indices out of range, names too long */
	RTW_REJ_WIRE,      /* wire format protobuf-c is never given (PROTOCOL.md
			    * "Validation"): a field tag longer than 4 bytes,
			    * an empty packed field */
	RTW_REJ_COUNT_     /* number of reasons */
} rtw_reject;

const char *rtw_reject_name(rtw_reject r);

/* The wire-format pre-scan rtw_decode runs before protobuf-c sees a
 * datagram: RTW_OK, RTW_REJ_WIRE for what protobuf-c 1.4.1 would parse
 * with undefined behaviour (a 5-byte tag varint: a signed shift overflow
 * in parse_tag_and_wiretype; an empty packed repeated field: memcpy to
 * NULL in parse_packed_repeated_member), or RTW_REJ_MALFORMED for bytes
 * that are not protobuf at all (protobuf-c refuses those too). It walks
 * nested messages through the generated descriptors. */
rtw_reject rtw_prescan(const uint8_t *data, size_t len);

/* Unpack and validate one datagram into the arena (reset first). On
 * success *out points into the arena and RTW_OK is returned. Validation
 * covers everything that does not need stream state: version, sizes, joint
 * ranges (first + count <= njoints <= RTW_MAX_JOINTS), arrays a multiple of
 * 3 (positions) or 4 (rotations), finite floats, name lengths, parents in
 * range and before the joint. */
rtw_reject rtw_decode(rtw_arena *a, const uint8_t *data, size_t len, rtw_packet **out);

/* The detail of those rules (PROTOCOL.md "Validation"): names are 1 to
 * RTW_MAX_NAME bytes without control characters (< 0x20, 0x7f); joint 0 is
 * the root (parent -1), every other joint's parent is in [0, index);
 * Units and UpAxis are known values; a rotation order is up to 3 distinct
 * letters of "XYZ"; optional per-joint arrays (rotation_order,
 * has_position, has_end, end_offsets) are empty or one entry (3 floats)
 * per joint of the part; a Pose part carries rotations and/or positions
 * for the same joint range; a Subscribe names at most RTW_MAX_SUB_STREAMS
 * streams; a Cookie is non-zero. Every part carries at least one joint.
 * An Announce's anchors are a multiple of 3 finite values, at most
 * RTW_MAX_ANCHORS anchors. A DistanceFrame part: node_a, node_b, distance
 * and confidence of equal length (0 .. RTW_MAX_DIST_PAIRS; a part may carry
 * no pair: a frame in which nothing was measured), node_a a joint index
 * (< RTW_MAX_JOINTS), node_b a joint index or an anchor (RTW_ANCHOR_NODE +
 * k, k < RTW_MAX_ANCHORS) and not node_a, distances finite and >= 0
 * (NaN / Inf: RTW_REJ_NONFINITE), confidences in [0, 1], 1 <= parts <=
 * RTW_MAX_DIST_PARTS and part < parts. What needs the announcement (a node
 * past the announced joints, an anchor not announced) is the daemon's. */

/* 1 if s is a valid stream or joint name (see above). */
int rtw_name_valid(const char *s);

/* Initialise p as an empty Packet of the current version (no body). */
void rtw_packet_init(rtw_packet *p);

/* Serialize p into buf (at most cap bytes). Returns the length, or 0 if it
 * does not fit. */
size_t rtw_encode(const rtw_packet *p, uint8_t *buf, size_t cap);

/* FNV-1a 32 of a skeleton: for each joint, its name bytes, a 0 byte, its
 * parent as int32 little endian and its three offsets as IEEE float32
 * little endian (-0 hashed as +0: proto3 encoders such as protobuf-c do not
 * send a -0 float field, so it arrives as +0). */
uint32_t rtw_skeleton_hash(int njoints, const char *const *names, const int *parents,
                           const float (*offsets)[3]);

/* ------------------------------------------------------------- splitting */

/* A callback receiving each encoded datagram of a split message. Returns 0
 * to go on, non-zero to stop (the split function then returns that). */
typedef int (*rtw_emit_fn)(void *ctx, const uint8_t *dgram, size_t len);

/* Split a template packet whose body holds the whole message (all joints in
 * its arrays, first = 0) into datagrams of at most RTW_MAX_DATAGRAM bytes
 * by joint range, greedily, and emit them in order. Works for Announce,
 * Frame, TargetSkeleton and Pose bodies (for a Pose, `parts` is filled in).
 * A DistanceFrame (all its pairs, part = 0; parts is ignored) is split the
 * same way by pair range, each part getting `part` and `parts`; one with no
 * pair is one part, and one that needs more than RTW_MAX_DIST_PARTS parts
 * or has arrays of different lengths or more than RTW_MAX_DIST_PAIRS pairs
 * is -1. An Announce's anchors go into every part.
 * The template is not modified. Returns 0, the callback's non-zero value, or
 * -1 if a single joint does not fit a datagram. (Also -1 for a template that
 * is not a whole message: first != 0, njoints neither 0 nor the array
 * length, optional arrays neither empty nor complete, no joint, more than
 * RTW_MAX_JOINTS. njoints 0 is filled in. Any other body is emitted as one
 * datagram, or -1 if it does not fit.) */
int rtw_split(const rtw_packet *whole, rtw_emit_fn emit, void *ctx);

/* ----------------------------------------------------------- reassembly */

/* Reassembles the parts of one message kind (frames, poses, announcements,
 * target skeletons) for one stream. (Not DistanceFrames: their parts are
 * independent, see PROTOCOL.md "Distance streams".) Holds one message in progress: a part
 * of a newer (session, sequence) replaces it; a part of an older one is
 * refused (late). Announcements and target skeletons are keyed by their
 * skeleton hash instead of a sequence. */
typedef struct rtw_asm {
	uint64_t session;
	uint64_t sequence;      /* or the skeleton hash */
	int active;
	int njoints;
	uint8_t have[RTW_MAX_JOINTS];
	int nhave;
	/* payload, by joint */
	float pos[RTW_MAX_JOINTS][3];
	float rot[RTW_MAX_JOINTS][4];
	char names[RTW_MAX_JOINTS][RTW_MAX_NAME + 1];
	int parents[RTW_MAX_JOINTS];
	float offsets[RTW_MAX_JOINTS][3];
	char rot_order[RTW_MAX_JOINTS][4];
	uint8_t has_position[RTW_MAX_JOINTS];
	/* the scalar fields of the last part seen (root, clocks, solver) */
	int has_rot, has_pos;
	/* ---- extension (fields after this line were added; the ones above
	 * are stable) */
	int kind;                      /* Retargetd__V1__Packet__BodyCase */
	char stream[RTW_MAX_NAME + 1];
	uint32_t skeleton_hash;        /* of the message (Frame/Pose: as sent) */
	int units, up;                 /* Announce, TargetSkeleton */
	float frame_time;              /* Announce, TargetSkeleton */
	int has_layout;                /* rot_order / has_position were sent */
	int has_ends;                  /* has_end / end_offsets were sent */
	uint8_t has_end[RTW_MAX_JOINTS];
	float end_offsets[RTW_MAX_JOINTS][3];
	int64_t capture_ns, receive_ns, publish_ns;
	float root[3];                 /* Pose root_x, root_y, root_z */
	uint32_t parts;                /* Pose */
	int has_solver;
	uint32_t iterations, flips_repaired;
	float stress, solve_us;
	int deadline_hit, converged;
	int nanchors; /* Announce: anchors of the latest part */
	float anchors[RTW_MAX_ANCHORS][3];
} rtw_asm;

typedef enum rtw_asm_result {
	RTW_ASM_PARTIAL = 0,  /* stored, more parts to come */
	RTW_ASM_COMPLETE = 1, /* all joints present: read the payload */
	RTW_ASM_LATE = 2,     /* older than the message in progress: dropped */
	RTW_ASM_DUPLICATE = 3,/* this joint range was already there: dropped */
	RTW_ASM_MISMATCH = 4, /* njoints differs from the message in progress */
	/* extension: */
	RTW_ASM_INVALID = 5,  /* complete, but an Announce / TargetSkeleton
			       * whose skeleton hash is not that of its joints
			       * or whose joint names repeat: dropped (the
			       * message is forgotten) */
} rtw_asm_result;

void rtw_asm_reset(rtw_asm *a);
/* Feed one decoded part (its body must be a Frame, Pose, Announce or
 * TargetSkeleton). */
rtw_asm_result rtw_asm_add(rtw_asm *a, const rtw_packet *p);

/* Details of rtw_asm_add (all of it is in PROTOCOL.md "Reassembly"):
 *  - Frames and poses are keyed by (session, sequence): a different session
 *    or a higher sequence starts a new message (the old one, complete or
 *    not, is forgotten); a lower sequence of the same session is LATE.
 *    Announcements are keyed by (session, skeleton hash), target skeletons
 *    by the skeleton hash: any other key starts a new message.
 *  - A part is DUPLICATE when all its joints are already there; a part
 *    that overlaps others only partly contributes its new joints.
 *  - A part of another kind or stream than the message in progress, or
 *    whose njoints (or, for a Pose, whose content: rotations / positions;
 *    for a skeleton, whether the channel layout / End Sites are given)
 *    differs from it, is a MISMATCH and is dropped.
 *  - A complete message stays until a newer one arrives, so its parts
 *    received again (a periodic re-announcement) are DUPLICATE; reset the
 *    assembler to accept it again.
 *  - On COMPLETE of an Announce / TargetSkeleton the hash is checked
 *    (rtw_skeleton_hash of the reassembled names, parents, offsets). */

/* rtw_skeleton_hash of the joints held by a (complete) assembler. */
uint32_t rtw_asm_hash(const rtw_asm *a);

/* Human-readable name of a result ("late"). */
const char *rtw_asm_result_name(rtw_asm_result r);

#endif
