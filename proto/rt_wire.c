/* retargetd wire helpers: decode into an arena, validate, encode, hash,
 * split by joint range, reassemble. See rt_wire.h and PROTOCOL.md.
 *
 * Nothing here allocates from the heap or keeps global state: decoding goes
 * through a bump allocator over the caller's rtw_arena, splitting builds
 * each part on the stack and reassembly fills the caller's rtw_asm.
 */
#include "rt_wire.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#define ARENA_ALIGN 16

/* ------------------------------------------------------------- arena */

static void *arena_alloc(void *data, size_t size)
{
	rtw_arena *a = data;
	size_t off = (a->used + (ARENA_ALIGN - 1)) & ~(size_t)(ARENA_ALIGN - 1);

	if (size == 0)
		size = 1;
	if (off > sizeof a->buf || size > sizeof a->buf - off) {
		a->exhausted = 1;
		return NULL;
	}
	a->used = off + size;
	return a->buf + off;
}

/* Everything goes when the arena is reset for the next datagram. */
static void arena_free(void *data, void *ptr)
{
	(void)data;
	(void)ptr;
}

/* -------------------------------------------------------- validation */

const char *rtw_reject_name(rtw_reject r)
{
	switch (r) {
	case RTW_OK: return "ok";
	case RTW_REJ_SIZE: return "size";
	case RTW_REJ_MALFORMED: return "malformed";
	case RTW_REJ_VERSION: return "version";
	case RTW_REJ_EMPTY: return "empty";
	case RTW_REJ_NONFINITE: return "nonfinite";
	case RTW_REJ_RANGE: return "range";
	case RTW_REJ_WIRE: return "wire";
	case RTW_REJ_COUNT_: break;
	}
	return "unknown";
}

int rtw_name_valid(const char *s)
{
	size_t n, i;

	if (!s)
		return 0;
	n = strnlen(s, RTW_MAX_NAME + 1);
	if (n < 1 || n > RTW_MAX_NAME)
		return 0;
	for (i = 0; i < n; i++) {
		unsigned char c = (unsigned char)s[i];
		if (c < 0x20 || c == 0x7f)
			return 0;
	}
	return 1;
}

static int finite_all(const float *v, size_t n)
{
	size_t i;

	for (i = 0; i < n; i++)
		if (!isfinite(v[i]))
			return 0;
	return 1;
}

/* Up to three distinct letters of "XYZ" (an empty order: no rotation
 * channels). */
static int rot_order_valid(const char *s)
{
	int seen = 0;
	size_t n, i;

	if (!s)
		return 0;
	n = strnlen(s, 4);
	if (n > 3)
		return 0;
	for (i = 0; i < n; i++) {
		int bit;
		switch (s[i]) {
		case 'X': bit = 1; break;
		case 'Y': bit = 2; break;
		case 'Z': bit = 4; break;
		default: return 0;
		}
		if (seen & bit)
			return 0;
		seen |= bit;
	}
	return 1;
}

/* njoints of the whole message, and first + count of this part in it. */
static rtw_reject check_range(uint32_t njoints, uint32_t first, size_t count)
{
	if (njoints < 1 || njoints > RTW_MAX_JOINTS)
		return RTW_REJ_RANGE;
	if (count < 1 || first >= njoints || count > (size_t)(njoints - first))
		return RTW_REJ_RANGE;
	return RTW_OK;
}

static int units_valid(int u)
{
	return u >= RETARGETD__V1__UNITS__UNITS_METRES && u <= RETARGETD__V1__UNITS__UNITS_CMU;
}

static int up_valid(int u)
{
	return u == RETARGETD__V1__UP_AXIS__UP_Y || u == RETARGETD__V1__UP_AXIS__UP_Z;
}

/* The joints of an Announce or TargetSkeleton part, and its optional
 * per-joint channel layout. */
static rtw_reject check_joints(uint32_t njoints, uint32_t first, size_t n,
			       Retargetd__V1__Joint *const *joints, size_t n_order,
			       char *const *order, size_t n_haspos)
{
	rtw_reject r = check_range(njoints, first, n);
	size_t i;
	int nonfinite = 0;

	if (r)
		return r;
	if ((n_order && n_order != n) || (n_haspos && n_haspos != n))
		return RTW_REJ_RANGE;
	for (i = 0; i < n; i++) {
		const Retargetd__V1__Joint *j = joints[i];
		long idx = (long)first + (long)i;
		if (!j || !rtw_name_valid(j->name))
			return RTW_REJ_RANGE;
		if (idx == 0 ? j->parent != -1 : (j->parent < 0 || j->parent >= idx))
			return RTW_REJ_RANGE;
		if (!isfinite(j->ox) || !isfinite(j->oy) || !isfinite(j->oz))
			nonfinite = 1;
		if (n_order && !rot_order_valid(order[i]))
			return RTW_REJ_RANGE;
	}
	return nonfinite ? RTW_REJ_NONFINITE : RTW_OK;
}

static rtw_reject check_announce(const Retargetd__V1__Announce *m)
{
	rtw_reject r;

	if (!rtw_name_valid(m->stream) || !units_valid(m->units) || !up_valid(m->up))
		return RTW_REJ_RANGE;
	r = check_joints(m->njoints, m->first, m->n_joints, m->joints, m->n_rotation_order,
			 m->rotation_order, m->n_has_position);
	if (r)
		return r;
	if (m->n_anchors % 3 || m->n_anchors > 3 * RTW_MAX_ANCHORS)
		return RTW_REJ_RANGE;
	if (!isfinite(m->frame_time) || !finite_all(m->anchors, m->n_anchors))
		return RTW_REJ_NONFINITE;
	if (m->frame_time < 0)
		return RTW_REJ_RANGE;
	return RTW_OK;
}

static rtw_reject check_target(const Retargetd__V1__TargetSkeleton *m)
{
	rtw_reject r;

	if (!rtw_name_valid(m->stream) || !units_valid(m->units) || !up_valid(m->up))
		return RTW_REJ_RANGE;
	r = check_joints(m->njoints, m->first, m->n_joints, m->joints, m->n_rotation_order,
			 m->rotation_order, m->n_has_position);
	if (r)
		return r;
	if (m->n_has_end ? m->n_has_end != m->n_joints || m->n_end_offsets != 3 * m->n_joints
			 : m->n_end_offsets != 0)
		return RTW_REJ_RANGE;
	if (!isfinite(m->frame_time) || !finite_all(m->end_offsets, m->n_end_offsets))
		return RTW_REJ_NONFINITE;
	if (m->frame_time < 0)
		return RTW_REJ_RANGE;
	return RTW_OK;
}

static rtw_reject check_frame(const Retargetd__V1__Frame *m)
{
	rtw_reject r;

	if (!rtw_name_valid(m->stream) || m->n_positions % 3)
		return RTW_REJ_RANGE;
	if ((r = check_range(m->njoints, m->first, m->n_positions / 3)))
		return r;
	return finite_all(m->positions, m->n_positions) ? RTW_OK : RTW_REJ_NONFINITE;
}

static int node_valid(uint32_t b)
{
	return b < RTW_MAX_JOINTS ||
	       (b >= RTW_ANCHOR_NODE && b < RTW_ANCHOR_NODE + RTW_MAX_ANCHORS);
}

/* One part of a distance frame: what can be checked without the
 * announcement (rt_wire.h). */
static rtw_reject check_distances(const Retargetd__V1__DistanceFrame *m)
{
	size_t n = m->n_node_a, i;
	int nonfinite = 0;

	if (!rtw_name_valid(m->stream))
		return RTW_REJ_RANGE;
	if (m->n_node_b != n || m->n_distance != n || m->n_confidence != n ||
	    n > RTW_MAX_DIST_PAIRS)
		return RTW_REJ_RANGE;
	if (m->parts < 1 || m->parts > RTW_MAX_DIST_PARTS || m->part >= m->parts)
		return RTW_REJ_RANGE;
	for (i = 0; i < n; i++) {
		float d = m->distance[i], c = m->confidence[i];
		/* anchors are only ever node_b */
		if (m->node_a[i] >= RTW_MAX_JOINTS || !node_valid(m->node_b[i]) ||
		    m->node_a[i] == m->node_b[i])
			return RTW_REJ_RANGE;
		if (!isfinite(d) || !isfinite(c))
			nonfinite = 1;
		else if (d < 0 || c < 0 || c > 1)
			return RTW_REJ_RANGE;
	}
	return nonfinite ? RTW_REJ_NONFINITE : RTW_OK;
}

static rtw_reject check_pose(const Retargetd__V1__Pose *m)
{
	size_t cr = m->n_rotations / 4, cp = m->n_positions / 3;
	rtw_reject r;

	if (!rtw_name_valid(m->stream) || m->n_rotations % 4 || m->n_positions % 3)
		return RTW_REJ_RANGE;
	if (cr && cp && cr != cp)
		return RTW_REJ_RANGE;
	if ((r = check_range(m->njoints, m->first, cr > cp ? cr : cp)))
		return r;
	if (m->parts > RTW_MAX_JOINTS)
		return RTW_REJ_RANGE;
	if (!isfinite(m->root_x) || !isfinite(m->root_y) || !isfinite(m->root_z) ||
	    !finite_all(m->rotations, m->n_rotations) || !finite_all(m->positions, m->n_positions))
		return RTW_REJ_NONFINITE;
	if (m->solver && (!isfinite(m->solver->stress) || !isfinite(m->solver->solve_us)))
		return RTW_REJ_NONFINITE;
	return RTW_OK;
}

static rtw_reject check_subscribe(const Retargetd__V1__Subscribe *m, size_t len)
{
	size_t i;

	if (len < RTW_SUBSCRIBE_MIN)
		return RTW_REJ_SIZE;
	if (m->n_streams > RTW_MAX_SUB_STREAMS)
		return RTW_REJ_RANGE;
	for (i = 0; i < m->n_streams; i++)
		if (!rtw_name_valid(m->streams[i]))
			return RTW_REJ_RANGE;
	return RTW_OK;
}

static rtw_reject check_packet(const rtw_packet *p, size_t len)
{
	switch (p->body_case) {
	case RETARGETD__V1__PACKET__BODY_ANNOUNCE: return check_announce(p->announce);
	case RETARGETD__V1__PACKET__BODY_FRAME: return check_frame(p->frame);
	case RETARGETD__V1__PACKET__BODY_ANNOUNCE_REQUEST:
		return rtw_name_valid(p->announce_request->stream) ? RTW_OK : RTW_REJ_RANGE;
	case RETARGETD__V1__PACKET__BODY_SUBSCRIBE: return check_subscribe(p->subscribe, len);
	case RETARGETD__V1__PACKET__BODY_UNSUBSCRIBE: return RTW_OK;
	case RETARGETD__V1__PACKET__BODY_COOKIE:
		return p->cookie->cookie ? RTW_OK : RTW_REJ_RANGE;
	case RETARGETD__V1__PACKET__BODY_TARGET: return check_target(p->target);
	case RETARGETD__V1__PACKET__BODY_POSE: return check_pose(p->pose);
	case RETARGETD__V1__PACKET__BODY_ERROR: return RTW_OK;
	case RETARGETD__V1__PACKET__BODY_DISTANCES: return check_distances(p->distances);
	case RETARGETD__V1__PACKET__BODY__NOT_SET:
	default: return RTW_REJ_EMPTY;
	}
}

/* ------------------------------------------------------ pre-scan */

/* A varint of at most max bytes at *p (before end): its value, or -1 if it
 * does not end within max bytes or before end. */
static int read_varint(const uint8_t **p, const uint8_t *end, unsigned max, uint64_t *v)
{
	uint64_t x = 0;

	for (unsigned i = 0; i < max; i++) {
		if (*p >= end)
			return -1;
		uint8_t b = *(*p)++;
		x |= (uint64_t)(b & 0x7f) << (7 * i);
		if (!(b & 0x80)) {
			*v = x;
			return (int)i + 1;
		}
	}
	return -1;
}

/* Types protobuf-c takes packed when they come length-delimited. */
static int packable(ProtobufCType t)
{
	return t != PROTOBUF_C_TYPE_STRING && t != PROTOBUF_C_TYPE_BYTES &&
	       t != PROTOBUF_C_TYPE_MESSAGE;
}

/* Our schema nests three deep (Packet > Announce > Joint); the bound only
 * matters for a descriptor that could recurse. */
#define PRESCAN_DEPTH 8

static rtw_reject prescan(const ProtobufCMessageDescriptor *desc, const uint8_t *p,
			  const uint8_t *end, int depth)
{
	while (p < end) {
		const uint8_t *at = p;
		uint64_t tag, n;
		/* a tag of 5 bytes or more is refused whatever it says:
		 * protobuf-c shifts its 5th byte as an int past bit 31 */
		if (read_varint(&p, end, 4, &tag) < 0)
			return p - at >= 4 && p < end ? RTW_REJ_WIRE : RTW_REJ_MALFORMED;
		uint32_t field = (uint32_t)(tag >> 3);
		if (field == 0)
			return RTW_REJ_MALFORMED;
		switch (tag & 7) {
		case 0: /* varint: protobuf-c reads at most 10 bytes */
			if (read_varint(&p, end, 10, &n) < 0)
				return RTW_REJ_MALFORMED;
			break;
		case 1: /* 64-bit */
			if (end - p < 8)
				return RTW_REJ_MALFORMED;
			p += 8;
			break;
		case 5: /* 32-bit */
			if (end - p < 4)
				return RTW_REJ_MALFORMED;
			p += 4;
			break;
		case 2: { /* length-delimited: a 5-byte length at most */
			if (read_varint(&p, end, 5, &n) < 0 || n > (uint64_t)(end - p))
				return RTW_REJ_MALFORMED;
			const ProtobufCFieldDescriptor *f =
				protobuf_c_message_descriptor_get_field(desc, field);
			if (f && f->label == PROTOBUF_C_LABEL_REPEATED && packable(f->type) &&
			    n == 0)
				return RTW_REJ_WIRE; /* an empty packed field */
			if (f && f->type == PROTOBUF_C_TYPE_MESSAGE) {
				if (depth >= PRESCAN_DEPTH)
					return RTW_REJ_MALFORMED;
				rtw_reject r = prescan(f->descriptor, p, p + n, depth + 1);
				if (r)
					return r;
			}
			p += n;
			break;
		}
		default: /* groups (3, 4) and 6, 7: not in proto3, refused by
			  * protobuf-c */
			return RTW_REJ_MALFORMED;
		}
	}
	return RTW_OK;
}

rtw_reject rtw_prescan(const uint8_t *data, size_t len)
{
	if (!data)
		return RTW_REJ_SIZE;
	return prescan(&retargetd__v1__packet__descriptor, data, data + len, 0);
}

rtw_reject rtw_decode(rtw_arena *a, const uint8_t *data, size_t len, rtw_packet **out)
{
	ProtobufCAllocator al = {arena_alloc, arena_free, a};
	rtw_packet *p;
	rtw_reject r;

	*out = NULL;
	if (!data || len == 0 || len > RTW_MAX_DATAGRAM)
		return RTW_REJ_SIZE;
	a->used = 0;
	a->exhausted = 0;
	/* what protobuf-c must not see (rtw_prescan) */
	if ((r = rtw_prescan(data, len)))
		return r;
	p = retargetd__v1__packet__unpack(&al, len, data);
	if (!p)
		return RTW_REJ_MALFORMED;
	if (p->version != RTW_VERSION)
		return RTW_REJ_VERSION;
	/* an unknown body (a newer peer) decodes as "not set" */
	if ((r = check_packet(p, len)))
		return r;
	*out = p;
	return RTW_OK;
}

void rtw_packet_init(rtw_packet *p)
{
	retargetd__v1__packet__init(p);
	p->version = RTW_VERSION;
}

size_t rtw_encode(const rtw_packet *p, uint8_t *buf, size_t cap)
{
	size_t n = protobuf_c_message_get_packed_size(&p->base);

	if (n == 0 || n > cap)
		return 0;
	return protobuf_c_message_pack(&p->base, buf);
}

/* -------------------------------------------------------------- hash */

#define FNV_BASIS 2166136261u
#define FNV_PRIME 16777619u

static uint32_t fnv_bytes(uint32_t h, const void *data, size_t n)
{
	const unsigned char *b = data;
	size_t i;

	for (i = 0; i < n; i++) {
		h ^= b[i];
		h *= FNV_PRIME;
	}
	return h;
}

static uint32_t fnv_u32le(uint32_t h, uint32_t v)
{
	unsigned char b[4] = {(unsigned char)v, (unsigned char)(v >> 8), (unsigned char)(v >> 16),
			      (unsigned char)(v >> 24)};
	return fnv_bytes(h, b, 4);
}

uint32_t rtw_skeleton_hash(int njoints, const char *const *names, const int *parents,
			   const float (*offsets)[3])
{
	uint32_t h = FNV_BASIS;
	int j, k;

	for (j = 0; j < njoints; j++) {
		const char *nm = names[j] ? names[j] : "";
		h = fnv_bytes(h, nm, strlen(nm) + 1); /* with its 0 byte */
		h = fnv_u32le(h, (uint32_t)(int32_t)parents[j]);
		for (k = 0; k < 3; k++) {
			/* -0 as +0: a proto3 encoder may drop a -0 field, which
			 * then decodes as +0 */
			float v = offsets[j][k] == 0 ? 0.0f : offsets[j][k];
			uint32_t bits;
			memcpy(&bits, &v, 4);
			h = fnv_u32le(h, bits);
		}
	}
	return h;
}

/* --------------------------------------------------------- splitting */

/* A working copy of the template: the packet and its body, whose arrays
 * point into the template's at the joint range being tried. */
typedef struct split_ctx {
	const rtw_packet *whole;
	rtw_packet pk;
	union {
		Retargetd__V1__Announce announce;
		Retargetd__V1__Frame frame;
		Retargetd__V1__TargetSkeleton target;
		Retargetd__V1__Pose pose;
	} b;
	size_t n; /* joints in the whole message */
} split_ctx;

/* Joints of the whole message, with the template checked for shape:
 * first = 0, njoints 0 or the array length, optional arrays empty or
 * complete. 0 if it is not a splittable, well-formed whole. */
static size_t whole_joints(const rtw_packet *w)
{
	size_t n;

	switch (w->body_case) {
	case RETARGETD__V1__PACKET__BODY_ANNOUNCE: {
		const Retargetd__V1__Announce *m = w->announce;
		n = m->n_joints;
		if (m->first || (m->njoints && m->njoints != n) ||
		    (m->n_rotation_order && m->n_rotation_order != n) ||
		    (m->n_has_position && m->n_has_position != n))
			return 0;
		return n;
	}
	case RETARGETD__V1__PACKET__BODY_TARGET: {
		const Retargetd__V1__TargetSkeleton *m = w->target;
		n = m->n_joints;
		if (m->first || (m->njoints && m->njoints != n) ||
		    (m->n_rotation_order && m->n_rotation_order != n) ||
		    (m->n_has_position && m->n_has_position != n) ||
		    (m->n_has_end && m->n_has_end != n) || m->n_end_offsets != 3 * m->n_has_end)
			return 0;
		return n;
	}
	case RETARGETD__V1__PACKET__BODY_FRAME: {
		const Retargetd__V1__Frame *m = w->frame;
		n = m->n_positions / 3;
		if (m->first || m->n_positions % 3 || (m->njoints && m->njoints != n))
			return 0;
		return n;
	}
	case RETARGETD__V1__PACKET__BODY_POSE: {
		const Retargetd__V1__Pose *m = w->pose;
		size_t cr = m->n_rotations / 4, cp = m->n_positions / 3;
		n = cr > cp ? cr : cp;
		if (m->first || m->n_rotations % 4 || m->n_positions % 3 || (cr && cp && cr != cp) ||
		    (m->njoints && m->njoints != n))
			return 0;
		return n;
	}
	default: return 0;
	}
}

static void split_init(split_ctx *c, const rtw_packet *w, size_t n)
{
	c->whole = w;
	c->pk = *w;
	c->n = n;
	switch (w->body_case) {
	case RETARGETD__V1__PACKET__BODY_ANNOUNCE:
		c->b.announce = *w->announce;
		c->b.announce.njoints = (uint32_t)n;
		c->pk.announce = &c->b.announce;
		break;
	case RETARGETD__V1__PACKET__BODY_TARGET:
		c->b.target = *w->target;
		c->b.target.njoints = (uint32_t)n;
		c->pk.target = &c->b.target;
		break;
	case RETARGETD__V1__PACKET__BODY_FRAME:
		c->b.frame = *w->frame;
		c->b.frame.njoints = (uint32_t)n;
		c->pk.frame = &c->b.frame;
		break;
	case RETARGETD__V1__PACKET__BODY_POSE:
		c->b.pose = *w->pose;
		c->b.pose.njoints = (uint32_t)n;
		/* while sizing, the largest value `parts` can take */
		c->b.pose.parts = (uint32_t)n;
		c->pk.pose = &c->b.pose;
		break;
	default: break;
	}
}

/* Point the working copy at joints [s, s + k). */
static void split_range(split_ctx *c, size_t s, size_t k)
{
	const rtw_packet *w = c->whole;

	switch (w->body_case) {
	case RETARGETD__V1__PACKET__BODY_ANNOUNCE: {
		const Retargetd__V1__Announce *m = w->announce;
		Retargetd__V1__Announce *b = &c->b.announce;
		b->first = (uint32_t)s;
		b->joints = m->joints + s;
		b->n_joints = k;
		if (m->n_rotation_order) {
			b->rotation_order = m->rotation_order + s;
			b->n_rotation_order = k;
		}
		if (m->n_has_position) {
			b->has_position = m->has_position + s;
			b->n_has_position = k;
		}
		break;
	}
	case RETARGETD__V1__PACKET__BODY_TARGET: {
		const Retargetd__V1__TargetSkeleton *m = w->target;
		Retargetd__V1__TargetSkeleton *b = &c->b.target;
		b->first = (uint32_t)s;
		b->joints = m->joints + s;
		b->n_joints = k;
		if (m->n_rotation_order) {
			b->rotation_order = m->rotation_order + s;
			b->n_rotation_order = k;
		}
		if (m->n_has_position) {
			b->has_position = m->has_position + s;
			b->n_has_position = k;
		}
		if (m->n_has_end) {
			b->has_end = m->has_end + s;
			b->n_has_end = k;
			b->end_offsets = m->end_offsets + 3 * s;
			b->n_end_offsets = 3 * k;
		}
		break;
	}
	case RETARGETD__V1__PACKET__BODY_FRAME: {
		Retargetd__V1__Frame *b = &c->b.frame;
		b->first = (uint32_t)s;
		b->positions = w->frame->positions + 3 * s;
		b->n_positions = 3 * k;
		break;
	}
	case RETARGETD__V1__PACKET__BODY_POSE: {
		const Retargetd__V1__Pose *m = w->pose;
		Retargetd__V1__Pose *b = &c->b.pose;
		b->first = (uint32_t)s;
		if (m->n_rotations) {
			b->rotations = m->rotations + 4 * s;
			b->n_rotations = 4 * k;
		}
		if (m->n_positions) {
			b->positions = m->positions + 3 * s;
			b->n_positions = 3 * k;
		}
		break;
	}
	default: break;
	}
}

static size_t split_size(split_ctx *c, size_t s, size_t k)
{
	split_range(c, s, k);
	return protobuf_c_message_get_packed_size(&c->pk.base);
}

/* A DistanceFrame, by pair range: every part independent (PROTOCOL.md
 * "Distance streams"), numbered part / parts. */
static void dist_range(Retargetd__V1__DistanceFrame *b, const Retargetd__V1__DistanceFrame *m,
                       size_t s, size_t k)
{
	b->node_a = m->node_a + s;
	b->node_b = m->node_b + s;
	b->distance = m->distance + s;
	b->confidence = m->confidence + s;
	b->n_node_a = b->n_node_b = b->n_distance = b->n_confidence = k;
}

static int split_distances(const rtw_packet *whole, rtw_emit_fn emit, void *ctx)
{
	const Retargetd__V1__DistanceFrame *m = whole->distances;
	uint8_t buf[RTW_MAX_DATAGRAM];
	size_t start[RTW_MAX_DIST_PARTS + 1];
	size_t n = m->n_node_a, s = 0, nparts = 0, i, len;
	Retargetd__V1__DistanceFrame b = *m;
	rtw_packet pk = *whole;
	int rc;

	if (m->n_node_b != n || m->n_distance != n || m->n_confidence != n ||
	    n > RTW_MAX_DIST_PAIRS || m->part)
		return -1;
	pk.distances = &b;
	/* while sizing, the largest values part and parts can take */
	b.part = RTW_MAX_DIST_PARTS - 1;
	b.parts = RTW_MAX_DIST_PARTS;
	do {
		size_t lo = n - s ? 1 : 0, hi = n - s;
		if (nparts == RTW_MAX_DIST_PARTS)
			return -1;
		dist_range(&b, m, s, lo);
		if (protobuf_c_message_get_packed_size(&pk.base) > RTW_MAX_DATAGRAM)
			return -1;
		while (lo < hi) {
			size_t mid = lo + (hi - lo + 1) / 2;
			dist_range(&b, m, s, mid);
			if (protobuf_c_message_get_packed_size(&pk.base) <= RTW_MAX_DATAGRAM)
				lo = mid;
			else
				hi = mid - 1;
		}
		start[nparts++] = s;
		s += lo;
	} while (s < n);
	start[nparts] = n;

	b.parts = (uint32_t)nparts;
	for (i = 0; i < nparts; i++) {
		b.part = (uint32_t)i;
		dist_range(&b, m, start[i], start[i + 1] - start[i]);
		len = rtw_encode(&pk, buf, sizeof buf);
		if (!len)
			return -1;
		if ((rc = emit(ctx, buf, len)))
			return rc;
	}
	return 0;
}

int rtw_split(const rtw_packet *whole, rtw_emit_fn emit, void *ctx)
{
	uint8_t buf[RTW_MAX_DATAGRAM];
	size_t start[RTW_MAX_JOINTS + 1];
	size_t n, s, nparts = 0, i, len;
	split_ctx c;
	int rc;

	if (whole->body_case == RETARGETD__V1__PACKET__BODY_DISTANCES)
		return split_distances(whole, emit, ctx);
	if (whole->body_case != RETARGETD__V1__PACKET__BODY_ANNOUNCE &&
	    whole->body_case != RETARGETD__V1__PACKET__BODY_TARGET &&
	    whole->body_case != RETARGETD__V1__PACKET__BODY_FRAME &&
	    whole->body_case != RETARGETD__V1__PACKET__BODY_POSE) {
		/* nothing to split: one datagram or nothing */
		len = rtw_encode(whole, buf, sizeof buf);
		return len ? emit(ctx, buf, len) : -1;
	}
	n = whole_joints(whole);
	if (n < 1 || n > RTW_MAX_JOINTS)
		return -1;
	split_init(&c, whole, n);

	/* Greedy: each part takes as many joints as fit (the packed size
	 * grows with the joint count, so a binary search finds the most). */
	for (s = 0; s < n; nparts++) {
		size_t lo = 1, hi = n - s;
		if (split_size(&c, s, 1) > RTW_MAX_DATAGRAM)
			return -1;
		while (lo < hi) {
			size_t mid = lo + (hi - lo + 1) / 2;
			if (split_size(&c, s, mid) <= RTW_MAX_DATAGRAM)
				lo = mid;
			else
				hi = mid - 1;
		}
		start[nparts] = s;
		s += lo;
	}
	start[nparts] = n;

	if (whole->body_case == RETARGETD__V1__PACKET__BODY_POSE)
		c.b.pose.parts = (uint32_t)nparts;
	for (i = 0; i < nparts; i++) {
		split_range(&c, start[i], start[i + 1] - start[i]);
		len = rtw_encode(&c.pk, buf, sizeof buf);
		if (!len)
			return -1;
		if ((rc = emit(ctx, buf, len)))
			return rc;
	}
	return 0;
}

/* -------------------------------------------------------- reassembly */

const char *rtw_asm_result_name(rtw_asm_result r)
{
	switch (r) {
	case RTW_ASM_PARTIAL: return "partial";
	case RTW_ASM_COMPLETE: return "complete";
	case RTW_ASM_LATE: return "late";
	case RTW_ASM_DUPLICATE: return "duplicate";
	case RTW_ASM_MISMATCH: return "mismatch";
	case RTW_ASM_INVALID: return "invalid";
	}
	return "unknown";
}

void rtw_asm_reset(rtw_asm *a)
{
	memset(a, 0, sizeof *a);
}

uint32_t rtw_asm_hash(const rtw_asm *a)
{
	const char *names[RTW_MAX_JOINTS];
	int j, n = a->njoints < RTW_MAX_JOINTS ? a->njoints : RTW_MAX_JOINTS;

	for (j = 0; j < n; j++)
		names[j] = a->names[j];
	return rtw_skeleton_hash(n, names, a->parents, (const float(*)[3])a->offsets);
}

/* What every part tells about the message it belongs to. */
typedef struct part_view {
	int kind;
	const char *stream;
	uint64_t session, key;
	int hash_keyed;
	uint32_t njoints, first;
	size_t count;
	int has_rot, has_pos, has_layout, has_ends;
} part_view;

static int view_part(const rtw_packet *p, part_view *v)
{
	memset(v, 0, sizeof *v);
	v->kind = p->body_case;
	switch (p->body_case) {
	case RETARGETD__V1__PACKET__BODY_FRAME: {
		const Retargetd__V1__Frame *m = p->frame;
		v->stream = m->stream;
		v->session = m->session;
		v->key = m->sequence;
		v->njoints = m->njoints;
		v->first = m->first;
		v->count = m->n_positions / 3;
		v->has_pos = 1;
		return 0;
	}
	case RETARGETD__V1__PACKET__BODY_POSE: {
		const Retargetd__V1__Pose *m = p->pose;
		size_t cr = m->n_rotations / 4, cp = m->n_positions / 3;
		v->stream = m->stream;
		v->session = m->session;
		v->key = m->sequence;
		v->njoints = m->njoints;
		v->first = m->first;
		v->count = cr > cp ? cr : cp;
		v->has_rot = cr > 0;
		v->has_pos = cp > 0;
		return 0;
	}
	case RETARGETD__V1__PACKET__BODY_ANNOUNCE: {
		const Retargetd__V1__Announce *m = p->announce;
		v->stream = m->stream;
		v->session = m->session;
		v->key = m->skeleton_hash;
		v->hash_keyed = 1;
		v->njoints = m->njoints;
		v->first = m->first;
		v->count = m->n_joints;
		v->has_layout = m->n_rotation_order > 0 || m->n_has_position > 0;
		return 0;
	}
	case RETARGETD__V1__PACKET__BODY_TARGET: {
		const Retargetd__V1__TargetSkeleton *m = p->target;
		v->stream = m->stream;
		v->key = m->skeleton_hash;
		v->hash_keyed = 1;
		v->njoints = m->njoints;
		v->first = m->first;
		v->count = m->n_joints;
		v->has_layout = m->n_rotation_order > 0 || m->n_has_position > 0;
		v->has_ends = m->n_has_end > 0;
		return 0;
	}
	default: return -1;
	}
}

static void asm_start(rtw_asm *a, const part_view *v)
{
	a->active = 1;
	a->kind = v->kind;
	a->session = v->session;
	a->sequence = v->key;
	a->njoints = (int)v->njoints;
	memset(a->have, 0, sizeof a->have);
	a->nhave = 0;
	a->has_rot = v->has_rot;
	a->has_pos = v->has_pos;
	a->has_layout = v->has_layout;
	a->has_ends = v->has_ends;
	a->has_solver = 0;
	snprintf(a->stream, sizeof a->stream, "%s", v->stream);
}

static void copy_joint(rtw_asm *a, int j, const Retargetd__V1__Joint *src)
{
	snprintf(a->names[j], sizeof a->names[j], "%s", src->name);
	a->parents[j] = src->parent;
	a->offsets[j][0] = src->ox;
	a->offsets[j][1] = src->oy;
	a->offsets[j][2] = src->oz;
}

static void copy_layout(rtw_asm *a, int j, char *const *order, const protobuf_c_boolean *haspos,
			size_t n_order, size_t n_haspos, size_t i)
{
	a->rot_order[j][0] = 0;
	if (n_order)
		snprintf(a->rot_order[j], sizeof a->rot_order[j], "%s", order[i]);
	a->has_position[j] = n_haspos ? haspos[i] != 0 : 0;
}

/* Store joint i of the part (global index j). */
static void store_joint(rtw_asm *a, const rtw_packet *p, size_t i, int j)
{
	switch (p->body_case) {
	case RETARGETD__V1__PACKET__BODY_FRAME:
		memcpy(a->pos[j], p->frame->positions + 3 * i, sizeof a->pos[j]);
		break;
	case RETARGETD__V1__PACKET__BODY_POSE: {
		const Retargetd__V1__Pose *m = p->pose;
		if (m->n_rotations)
			memcpy(a->rot[j], m->rotations + 4 * i, sizeof a->rot[j]);
		if (m->n_positions)
			memcpy(a->pos[j], m->positions + 3 * i, sizeof a->pos[j]);
		break;
	}
	case RETARGETD__V1__PACKET__BODY_ANNOUNCE: {
		const Retargetd__V1__Announce *m = p->announce;
		copy_joint(a, j, m->joints[i]);
		copy_layout(a, j, m->rotation_order, m->has_position, m->n_rotation_order,
			    m->n_has_position, i);
		break;
	}
	case RETARGETD__V1__PACKET__BODY_TARGET: {
		const Retargetd__V1__TargetSkeleton *m = p->target;
		copy_joint(a, j, m->joints[i]);
		copy_layout(a, j, m->rotation_order, m->has_position, m->n_rotation_order,
			    m->n_has_position, i);
		a->has_end[j] = m->n_has_end ? m->has_end[i] != 0 : 0;
		if (m->n_has_end)
			memcpy(a->end_offsets[j], m->end_offsets + 3 * i, sizeof a->end_offsets[j]);
		else
			memset(a->end_offsets[j], 0, sizeof a->end_offsets[j]);
		break;
	}
	default: break;
	}
}

/* The message-wide fields, from the latest part. */
static void store_scalars(rtw_asm *a, const rtw_packet *p)
{
	switch (p->body_case) {
	case RETARGETD__V1__PACKET__BODY_FRAME:
		a->skeleton_hash = p->frame->skeleton_hash;
		a->capture_ns = p->frame->capture_ns;
		break;
	case RETARGETD__V1__PACKET__BODY_POSE: {
		const Retargetd__V1__Pose *m = p->pose;
		a->skeleton_hash = m->skeleton_hash;
		a->capture_ns = m->capture_ns;
		a->receive_ns = m->receive_ns;
		a->publish_ns = m->publish_ns;
		a->root[0] = m->root_x;
		a->root[1] = m->root_y;
		a->root[2] = m->root_z;
		a->parts = m->parts;
		if (m->solver) {
			a->has_solver = 1;
			a->iterations = m->solver->iterations;
			a->stress = m->solver->stress;
			a->solve_us = m->solver->solve_us;
			a->deadline_hit = m->solver->deadline_hit != 0;
			a->flips_repaired = m->solver->flips_repaired;
			a->converged = m->solver->converged != 0;
		}
		break;
	}
	case RETARGETD__V1__PACKET__BODY_ANNOUNCE: {
		const Retargetd__V1__Announce *m = p->announce;
		size_t k;
		a->skeleton_hash = m->skeleton_hash;
		a->units = m->units;
		a->up = m->up;
		a->frame_time = m->frame_time;
		a->nanchors = (int)(m->n_anchors / 3);
		if (a->nanchors > RTW_MAX_ANCHORS)
			a->nanchors = RTW_MAX_ANCHORS; /* (refused by rtw_decode) */
		for (k = 0; k < 3 * (size_t)a->nanchors; k++)
			a->anchors[k / 3][k % 3] = m->anchors[k];
		break;
	}
	case RETARGETD__V1__PACKET__BODY_TARGET:
		a->skeleton_hash = p->target->skeleton_hash;
		a->units = p->target->units;
		a->up = p->target->up;
		a->frame_time = p->target->frame_time;
		break;
	default: break;
	}
}

static int names_unique(const rtw_asm *a)
{
	int i, k;

	for (i = 1; i < a->njoints; i++)
		for (k = 0; k < i; k++)
			if (!strcmp(a->names[i], a->names[k]))
				return 0;
	return 1;
}

rtw_asm_result rtw_asm_add(rtw_asm *a, const rtw_packet *p)
{
	part_view v;
	size_t i;
	int fresh = 0;

	if (view_part(p, &v) || v.njoints < 1 || v.njoints > RTW_MAX_JOINTS || v.count < 1 ||
	    v.first >= v.njoints || v.count > v.njoints - v.first)
		return RTW_ASM_MISMATCH;
	if (a->active) {
		int newer;
		if (v.kind != a->kind || strcmp(v.stream, a->stream))
			return RTW_ASM_MISMATCH;
		if (v.hash_keyed)
			newer = v.session != a->session || v.key != a->sequence;
		else if (v.session != a->session || v.key > a->sequence)
			newer = 1;
		else if (v.key < a->sequence)
			return RTW_ASM_LATE;
		else
			newer = 0;
		if (!newer &&
		    ((int)v.njoints != a->njoints || v.has_rot != a->has_rot ||
		     v.has_pos != a->has_pos || v.has_layout != a->has_layout ||
		     v.has_ends != a->has_ends))
			return RTW_ASM_MISMATCH;
		if (newer)
			fresh = 1;
	} else {
		fresh = 1;
	}
	if (fresh)
		asm_start(a, &v);

	int added = 0;
	for (i = 0; i < v.count; i++) {
		int j = (int)(v.first + i);
		if (a->have[j])
			continue;
		store_joint(a, p, i, j);
		a->have[j] = 1;
		a->nhave++;
		added++;
	}
	if (!added)
		return RTW_ASM_DUPLICATE;
	store_scalars(a, p);
	if (a->nhave < a->njoints)
		return RTW_ASM_PARTIAL;
	if (v.hash_keyed && (rtw_asm_hash(a) != a->skeleton_hash || !names_unique(a))) {
		a->active = 0;
		return RTW_ASM_INVALID;
	}
	return RTW_ASM_COMPLETE;
}
