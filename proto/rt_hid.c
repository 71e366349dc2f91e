/* rt_hid: the HID sensor report format (see rt_hid.h and HID.md). */
#include "rt_hid.h"

#include <stdarg.h>
#include <stdio.h>
#include <string.h>

/* Offsets (HID.md "Input reports"). */
#define OFF_SEQ   1
#define OFF_TIME  3
#define OFF_FLAGS 7
#define OFF_COUNT 8
#define OFF_SLOTS 9
#define DIST_SLOT 5
#define POS_SLOT  7
#define POS_END   (OFF_SLOTS + RT_HID_POS_SLOTS * POS_SLOT) /* 58: 6 zero bytes follow */

#define IDENT_MODEL 8
#define IDENT_END   (IDENT_MODEL + RT_HID_MODEL_LEN) /* 40: zero to the end */
#define CONFIG_END  4

/* Globals once, then one main item per report: every report is 63 bytes
 * after its ID. Logical Maximum 255 takes two bytes (0x26 0xFF 0x00):
 * the one-byte form 0x25 0xFF would be -1, item data being signed. */
/* clang-format off */
#define RT_HID_DESCRIPTOR(usage)                                                \
	{                                                                       \
		0x06, 0x52, 0xFF,       /* Usage Page (Vendor 0xFF52) */        \
		0x09, (usage),          /* Usage (suit 0x01 / tracker 0x02) */  \
		0xA1, 0x01,             /* Collection (Application) */          \
		0x15, 0x00,             /*   Logical Minimum (0) */             \
		0x26, 0xFF, 0x00,       /*   Logical Maximum (255) */           \
		0x75, 0x08,             /*   Report Size (8) */                 \
		0x95, 0x3F,             /*   Report Count (63) */               \
		0x85, RT_HID_ID_DIST,   /*   Report ID (1) */                   \
		0x09, 0x10,             /*   Usage (0x10: distances) */         \
		0x81, 0x02,             /*   Input (Data,Var,Abs) */            \
		0x85, RT_HID_ID_POS,    /*   Report ID (2) */                   \
		0x09, 0x11,             /*   Usage (0x11: positions) */         \
		0x81, 0x02,             /*   Input (Data,Var,Abs) */            \
		0x85, RT_HID_ID_IDENT,  /*   Report ID (3) */                   \
		0x09, 0x12,             /*   Usage (0x12: identification) */    \
		0xB1, 0x02,             /*   Feature (Data,Var,Abs) */          \
		0x85, RT_HID_ID_CONFIG, /*   Report ID (4) */                   \
		0x09, 0x13,             /*   Usage (0x13: configuration) */     \
		0xB1, 0x02,             /*   Feature (Data,Var,Abs) */          \
		0xC0,                   /* End Collection */                    \
	}
/* clang-format on */

const uint8_t rt_hid_descriptor_suit[RT_HID_DESCRIPTOR_LEN] = RT_HID_DESCRIPTOR(RT_HID_USAGE_SUIT);
const uint8_t rt_hid_descriptor_tracker[RT_HID_DESCRIPTOR_LEN] =
    RT_HID_DESCRIPTOR(RT_HID_USAGE_TRACKER);

const char *rt_hid_status_name(int st)
{
	static const char *const names[RT_HID_STATUS_COUNT] = {
	    "ok",   "short", "oversized", "report_id", "count",
	    "node", "flags", "padding",   "field",     "invalid",
	};
	return st <= 0 && st > -RT_HID_STATUS_COUNT ? names[-st] : "unknown";
}

static int fail(char *why, size_t cap, int st, const char *fmt, ...)
    __attribute__((format(printf, 4, 5)));
static int fail(char *why, size_t cap, int st, const char *fmt, ...)
{
	if (why && cap) {
		va_list ap;
		va_start(ap, fmt);
		vsnprintf(why, cap, fmt, ap);
		va_end(ap);
	}
	return st;
}

static int check_len(const uint8_t *buf, size_t len, char *why, size_t cap)
{
	if (!buf || len < RT_HID_REPORT_LEN)
		return fail(why, cap, RT_HID_SHORT, "short: %zu bytes (a report is exactly %d)",
		            buf ? len : 0, RT_HID_REPORT_LEN);
	if (len > RT_HID_REPORT_LEN)
		return fail(why, cap, RT_HID_OVERSIZED,
		            "oversized: %zu bytes (a report is exactly %d)", len,
		            RT_HID_REPORT_LEN);
	return RT_HID_OK;
}

/* First non-zero byte in buf[from, to), or -1. */
static int nonzero(const uint8_t *buf, int from, int to)
{
	for (int i = from; i < to; i++)
		if (buf[i])
			return i;
	return -1;
}

static int valid_b(unsigned b)
{
	return b < RT_HID_MAX_NODES ||
	       (b >= RT_HID_ANCHOR_BASE && b < RT_HID_ANCHOR_BASE + RT_HID_MAX_ANCHORS);
}

/* The rules shared by parse and pack, on the decoded fields. */
static int check_dist(const rt_hid_dist *m, int k, char *why, size_t cap)
{
	if (m->a >= RT_HID_MAX_NODES)
		return fail(why, cap, RT_HID_BAD_NODE,
		            "slot %d: node_a 0x%02x is not a body node (0..63; anchors only as "
		            "node_b)",
		            k, m->a);
	if (!valid_b(m->b))
		return fail(why, cap, RT_HID_BAD_NODE,
		            "slot %d: node_b 0x%02x is neither a body node (0..63) nor an anchor "
		            "(0x80..0x8f)",
		            k, m->b);
	if (m->a == m->b)
		return fail(why, cap, RT_HID_BAD_NODE, "slot %d: node_a and node_b are both %u", k,
		            m->a);
	return RT_HID_OK;
}

static int check_pos(const rt_hid_pos *p, int k, char *why, size_t cap)
{
	if (p->node >= RT_HID_MAX_NODES)
		return fail(why, cap, RT_HID_BAD_NODE,
		            "slot %d: node 0x%02x is not a body node (0..63)", k, p->node);
	return RT_HID_OK;
}

static int check_header(int id, uint8_t flags, int n, char *why, size_t cap)
{
	int slots = id == RT_HID_ID_DIST ? RT_HID_DIST_SLOTS : RT_HID_POS_SLOTS;
	if (flags & ~RT_HID_FLAG_LAST)
		return fail(why, cap, RT_HID_BAD_FLAGS,
		            "report 0x%02x: flags 0x%02x: reserved bits set (only bit 0, last of "
		            "frame)",
		            id, flags);
	if (n < 0 || n > slots)
		return fail(why, cap, RT_HID_BAD_COUNT, "report 0x%02x: count %d > %d slots", id, n,
		            slots);
	return RT_HID_OK;
}

int rt_hid_parse_input(const uint8_t *buf, size_t len, rt_hid_input *out, char *why, size_t cap)
{
	int rc = check_len(buf, len, why, cap);
	if (rc)
		return rc;
	int id = buf[0];
	if (id != RT_HID_ID_DIST && id != RT_HID_ID_POS)
		return fail(
		    why, cap, RT_HID_BAD_ID,
		    "report ID 0x%02x is not an input report (0x01 distances, 0x02 positions)", id);
	rt_hid_input in;
	memset(&in, 0, sizeof in);
	in.id = (uint8_t)id;
	in.seq = rt_hid_get16(buf + OFF_SEQ);
	in.time_us = rt_hid_get32(buf + OFF_TIME);
	in.flags = buf[OFF_FLAGS];
	in.n = buf[OFF_COUNT];
	if ((rc = check_header(id, in.flags, in.n, why, cap)))
		return rc;
	if (id == RT_HID_ID_DIST) {
		for (int k = 0; k < in.n; k++) {
			const uint8_t *s = buf + OFF_SLOTS + k * DIST_SLOT;
			rt_hid_dist *m = &in.dist[k];
			m->a = s[0];
			m->b = s[1];
			m->mm = rt_hid_get16(s + 2);
			m->conf = s[4];
			if ((rc = check_dist(m, k, why, cap)))
				return rc;
		}
		int z = nonzero(buf, OFF_SLOTS + in.n * DIST_SLOT, RT_HID_REPORT_LEN);
		if (z >= 0)
			return fail(
			    why, cap, RT_HID_NONZERO,
			    "report 0x01: byte %d not zero (count %d: slots %d..10 are unused)", z,
			    in.n, in.n);
	} else {
		uint64_t seen = 0;
		for (int k = 0; k < in.n; k++) {
			const uint8_t *s = buf + OFF_SLOTS + k * POS_SLOT;
			rt_hid_pos *p = &in.pos[k];
			p->node = s[0];
			p->x = (int16_t)rt_hid_get16(s + 1);
			p->y = (int16_t)rt_hid_get16(s + 3);
			p->z = (int16_t)rt_hid_get16(s + 5);
			if ((rc = check_pos(p, k, why, cap)))
				return rc;
			if (seen >> p->node & 1)
				return fail(why, cap, RT_HID_BAD_NODE,
				            "slot %d: node %u twice in one report", k, p->node);
			seen |= 1ull << p->node;
		}
		int z = nonzero(buf, OFF_SLOTS + in.n * POS_SLOT, RT_HID_REPORT_LEN);
		if (z >= 0)
			return fail(why, cap, RT_HID_NONZERO,
			            "report 0x02: byte %d not zero (count %d: %s)", z, in.n,
			            z >= POS_END ? "bytes 58..63 are reserved" : "unused slot");
	}
	if (out)
		*out = in;
	return RT_HID_OK;
}

int rt_hid_pack_input(const rt_hid_input *in, uint8_t out[RT_HID_REPORT_LEN], char *why, size_t cap)
{
	if (!in || !out)
		return fail(why, cap, RT_HID_INVALID, "no report or no buffer");
	if (in->id != RT_HID_ID_DIST && in->id != RT_HID_ID_POS)
		return fail(why, cap, RT_HID_BAD_ID, "report ID 0x%02x is not an input report",
		            in->id);
	int rc = check_header(in->id, in->flags, in->n, why, cap);
	if (rc)
		return rc;
	uint8_t b[RT_HID_REPORT_LEN];
	memset(b, 0, sizeof b);
	b[0] = in->id;
	rt_hid_put16(b + OFF_SEQ, in->seq);
	rt_hid_put32(b + OFF_TIME, in->time_us);
	b[OFF_FLAGS] = in->flags;
	b[OFF_COUNT] = (uint8_t)in->n;
	uint64_t seen = 0;
	for (int k = 0; k < in->n; k++) {
		if (in->id == RT_HID_ID_DIST) {
			const rt_hid_dist *m = &in->dist[k];
			if ((rc = check_dist(m, k, why, cap)))
				return rc;
			uint8_t *s = b + OFF_SLOTS + k * DIST_SLOT;
			s[0] = m->a;
			s[1] = m->b;
			rt_hid_put16(s + 2, m->mm);
			s[4] = m->conf;
		} else {
			const rt_hid_pos *p = &in->pos[k];
			if ((rc = check_pos(p, k, why, cap)))
				return rc;
			if (seen >> p->node & 1)
				return fail(why, cap, RT_HID_BAD_NODE,
				            "slot %d: node %u twice in one report", k, p->node);
			seen |= 1ull << p->node;
			uint8_t *s = b + OFF_SLOTS + k * POS_SLOT;
			s[0] = p->node;
			rt_hid_put16(s + 1, (uint16_t)p->x);
			rt_hid_put16(s + 3, (uint16_t)p->y);
			rt_hid_put16(s + 5, (uint16_t)p->z);
		}
	}
	memcpy(out, b, sizeof b);
	return RT_HID_REPORT_LEN;
}

/* ------------------------------------------------------------ features */

static int check_ident(const rt_hid_ident *id, char *why, size_t cap)
{
	if (id->version < 1)
		return fail(why, cap, RT_HID_BAD_FIELD, "identification: protocol version 0");
	if (id->kind != RT_HID_KIND_SUIT && id->kind != RT_HID_KIND_TRACKER)
		return fail(why, cap, RT_HID_BAD_FIELD,
		            "identification: kind %u (1 suit, 2 tracker)", id->kind);
	if (id->nodes > RT_HID_MAX_NODES)
		return fail(why, cap, RT_HID_BAD_FIELD, "identification: %u nodes (at most 64)",
		            id->nodes);
	if (id->anchors > RT_HID_MAX_ANCHORS)
		return fail(why, cap, RT_HID_BAD_FIELD, "identification: %u anchors (at most 16)",
		            id->anchors);
	return RT_HID_OK;
}

int rt_hid_parse_ident(const uint8_t *buf, size_t len, rt_hid_ident *out, char *why, size_t cap)
{
	int rc = check_len(buf, len, why, cap);
	if (rc)
		return rc;
	if (buf[0] != RT_HID_ID_IDENT)
		return fail(why, cap, RT_HID_BAD_ID, "report ID 0x%02x, not 0x03 (identification)",
		            buf[0]);
	rt_hid_ident id;
	memset(&id, 0, sizeof id);
	id.version = buf[1];
	id.kind = buf[2];
	id.nodes = buf[3];
	id.anchors = buf[4];
	id.max_rate_hz = rt_hid_get16(buf + 5);
	if ((rc = check_ident(&id, why, cap)))
		return rc;
	/* the model: printable ASCII, then NUL padding */
	int end = IDENT_MODEL;
	while (end < IDENT_END && buf[end])
		end++;
	for (int i = IDENT_MODEL; i < end; i++)
		if (buf[i] < 0x20 || buf[i] > 0x7e)
			return fail(why, cap, RT_HID_BAD_FIELD,
			            "identification: model name byte %d is 0x%02x (printable ASCII "
			            "only)",
			            i, buf[i]);
	int z = nonzero(buf, end, IDENT_END);
	if (z >= 0)
		return fail(why, cap, RT_HID_NONZERO,
		            "identification: model name not NUL-padded (byte %d)", z);
	if (id.version == RT_HID_PROTOCOL_VERSION) {
		if (buf[7])
			return fail(why, cap, RT_HID_NONZERO,
			            "identification: reserved byte 7 is 0x%02x", buf[7]);
		if ((z = nonzero(buf, IDENT_END, RT_HID_REPORT_LEN)) >= 0)
			return fail(why, cap, RT_HID_NONZERO,
			            "identification: reserved byte %d not zero", z);
	}
	memcpy(id.model, buf + IDENT_MODEL, (size_t)(end - IDENT_MODEL));
	id.model[end - IDENT_MODEL] = 0;
	if (out)
		*out = id;
	return RT_HID_OK;
}

int rt_hid_pack_ident(const rt_hid_ident *in, uint8_t out[RT_HID_REPORT_LEN], char *why, size_t cap)
{
	if (!in || !out)
		return fail(why, cap, RT_HID_INVALID, "no report or no buffer");
	int rc = check_ident(in, why, cap);
	if (rc)
		return rc;
	size_t ml = strnlen(in->model, sizeof in->model);
	if (ml > RT_HID_MODEL_LEN)
		return fail(why, cap, RT_HID_INVALID, "model name longer than 32 bytes");
	for (size_t i = 0; i < ml; i++)
		if ((unsigned char)in->model[i] < 0x20 || (unsigned char)in->model[i] > 0x7e)
			return fail(why, cap, RT_HID_INVALID,
			            "model name byte %zu is not printable ASCII", i);
	memset(out, 0, RT_HID_REPORT_LEN);
	out[0] = RT_HID_ID_IDENT;
	out[1] = in->version;
	out[2] = in->kind;
	out[3] = in->nodes;
	out[4] = in->anchors;
	rt_hid_put16(out + 5, in->max_rate_hz);
	memcpy(out + IDENT_MODEL, in->model, ml);
	return RT_HID_REPORT_LEN;
}

int rt_hid_parse_config(const uint8_t *buf, size_t len, rt_hid_config *out, char *why, size_t cap)
{
	int rc = check_len(buf, len, why, cap);
	if (rc)
		return rc;
	if (buf[0] != RT_HID_ID_CONFIG)
		return fail(why, cap, RT_HID_BAD_ID, "report ID 0x%02x, not 0x04 (configuration)",
		            buf[0]);
	if (buf[3] & ~RT_HID_CONFIG_STREAMING)
		return fail(why, cap, RT_HID_BAD_FLAGS,
		            "configuration: flags 0x%02x: reserved bits set (only bit 0, "
		            "streaming)",
		            buf[3]);
	int z = nonzero(buf, CONFIG_END, RT_HID_REPORT_LEN);
	if (z >= 0)
		return fail(why, cap, RT_HID_NONZERO, "configuration: reserved byte %d not zero",
		            z);
	if (out) {
		out->rate_hz = rt_hid_get16(buf + 1);
		out->streaming = buf[3] & RT_HID_CONFIG_STREAMING;
	}
	return RT_HID_OK;
}

int rt_hid_pack_config(const rt_hid_config *in, uint8_t out[RT_HID_REPORT_LEN], char *why,
                       size_t cap)
{
	if (!in || !out)
		return fail(why, cap, RT_HID_INVALID, "no report or no buffer");
	if (in->streaming != 0 && in->streaming != 1)
		return fail(why, cap, RT_HID_INVALID, "streaming must be 0 or 1");
	memset(out, 0, RT_HID_REPORT_LEN);
	out[0] = RT_HID_ID_CONFIG;
	rt_hid_put16(out + 1, in->rate_hz);
	out[3] = (uint8_t)in->streaming;
	return RT_HID_REPORT_LEN;
}
