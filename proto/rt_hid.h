/* rt_hid: the HID sensor report format of proto/HID.md — the report
 * descriptor and a pack and a parse function for every report.
 *
 * Used by the daemon (daemon/inputs/devices/rd_device.c) and by the device emulators of the
 * kernel-device tests (tests/vm/): it depends on nothing but libc, so an
 * emulator links it without the daemon.
 *
 * Every report is RT_HID_REPORT_LEN (64) bytes including its report ID,
 * multi-byte fields little endian. A parse function takes the bytes exactly
 * as read (hidraw and hidapi include the report ID byte; so do the
 * vendor-class interrupt packets) and their length, and accepts a report
 * only if every rule of HID.md holds: the length is exactly 64 (anything
 * else is RT_HID_SHORT or RT_HID_OVERSIZED), the report ID is the one
 * expected, the count is at most the slots, node ids are in range, reserved
 * bits and every unused byte are zero. The pack functions check the same
 * rules on what they are given, so what they write always parses; a test
 * that wants garbage writes the bytes itself.
 *
 * Return convention (one negative enum, as rt_error.h): parse returns
 * RT_HID_OK (0) or a negative rt_hid_status; pack returns the number of
 * bytes written (64) or a negative rt_hid_status. `why` (may be NULL) gets
 * one human-readable line on failure ("slot 3: node_b 0x45 is neither a body
 * node (0..63) nor an anchor (0x80..0x8f)").
 */
#ifndef RT_HID_H
#define RT_HID_H

#include <stddef.h>
#include <stdint.h>

#define RT_HID_USAGE_PAGE    0xFF52 /* vendor-defined page 0xFF52 ("R") */
#define RT_HID_USAGE_SUIT    0x01   /* application collection: distance suit */
#define RT_HID_USAGE_TRACKER 0x02   /* application collection: position tracker */
#define RT_HID_REPORT_LEN    64     /* every report, report ID included */

#define RT_HID_ID_DIST   0x01 /* input: distance measurements */
#define RT_HID_ID_POS    0x02 /* input: node positions */
#define RT_HID_ID_IDENT  0x03 /* feature (GET): identification */
#define RT_HID_ID_CONFIG 0x04 /* feature (GET/SET): configuration */

#define RT_HID_DIST_SLOTS       11   /* measurements per 0x01 report */
#define RT_HID_POS_SLOTS        7    /* positions per 0x02 report */
#define RT_HID_MAX_NODES        64   /* body node ids 0..63 */
#define RT_HID_ANCHOR_BASE      0x80 /* node_b 0x80 + k: room anchor k */
#define RT_HID_MAX_ANCHORS      16
#define RT_HID_FLAG_LAST        0x01 /* last report of its frame */
#define RT_HID_CONFIG_STREAMING 0x01
#define RT_HID_PROTOCOL_VERSION 1
#define RT_HID_KIND_SUIT        1
#define RT_HID_KIND_TRACKER     2
#define RT_HID_MODEL_LEN        32

/* The default device IDs: pid.codes' open-source vendor ID and a
 * PLACEHOLDER product ID, until one is allocated. */
#define RT_HID_DEFAULT_VID 0x1209
#define RT_HID_DEFAULT_PID 0x7650

/* Vendor-class variant (libusb): interface class 0xFF, one interrupt IN
 * endpoint of 64-byte packets carrying the input reports; the feature
 * reports through vendor control requests to the interface
 * (bmRequestType 0xC1 IN / 0x41 OUT, bRequest = the report ID, wValue 0,
 * wIndex = the interface number, wLength 64), whose data stage is the
 * feature report itself, report ID byte first. */
#define RT_HID_VENDOR_CLASS 0xFF
#define RT_HID_REQTYPE_IN   0xC1 /* device-to-host | vendor | interface */
#define RT_HID_REQTYPE_OUT  0x41 /* host-to-device | vendor | interface */
#define RT_HID_REQ_IDENT    RT_HID_ID_IDENT
#define RT_HID_REQ_CONFIG   RT_HID_ID_CONFIG

/* The report descriptors (HID.md lists them byte by byte): a suit's and a
 * tracker's differ only in the application collection's usage. */
#define RT_HID_DESCRIPTOR_LEN 41
extern const uint8_t rt_hid_descriptor_suit[RT_HID_DESCRIPTOR_LEN];
extern const uint8_t rt_hid_descriptor_tracker[RT_HID_DESCRIPTOR_LEN];

typedef enum rt_hid_status {
	RT_HID_OK = 0,
	RT_HID_SHORT = -1,     /* fewer than 64 bytes */
	RT_HID_OVERSIZED = -2, /* more than 64 bytes */
	RT_HID_BAD_ID = -3,    /* not the report ID expected (or not an input report) */
	RT_HID_BAD_COUNT = -4, /* count larger than the slots */
	RT_HID_BAD_NODE = -5,  /* a node id out of range, a == b, a node twice */
	RT_HID_BAD_FLAGS = -6, /* a reserved flag bit set */
	RT_HID_NONZERO = -7,   /* an unused slot or reserved byte not zero */
	RT_HID_BAD_FIELD = -8, /* identification: version 0, unknown kind, counts */
	RT_HID_INVALID = -9,   /* pack: an argument the format cannot carry */
} rt_hid_status;
#define RT_HID_STATUS_COUNT 10 /* RT_HID_OK .. -RT_HID_INVALID */

/* "ok", "short", "oversized", "report_id", "count", "node", "flags",
 * "padding", "field", "invalid"; never NULL. */
const char *rt_hid_status_name(int status);

typedef struct rt_hid_dist {
	uint8_t a;    /* body node 0..63 */
	uint8_t b;    /* body node 0..63 (!= a), or RT_HID_ANCHOR_BASE + k */
	uint16_t mm;  /* distance, millimetres */
	uint8_t conf; /* confidence 1..255; 0: no measurement in this slot */
} rt_hid_dist;

typedef struct rt_hid_pos {
	uint8_t node;    /* body node 0..63, at most once per report */
	int16_t x, y, z; /* millimetres, right-handed, Y up */
} rt_hid_pos;

/* An input report (0x01 or 0x02). */
typedef struct rt_hid_input {
	uint8_t id;       /* RT_HID_ID_DIST or RT_HID_ID_POS */
	uint16_t seq;     /* frame sequence, wraps; the same in every report of a frame */
	uint32_t time_us; /* device timestamp, microseconds, wraps (device clock) */
	uint8_t flags;    /* RT_HID_FLAG_LAST */
	int n;            /* measurements (<= 11) or positions (<= 7) used */
	rt_hid_dist dist[RT_HID_DIST_SLOTS]; /* id 0x01 */
	rt_hid_pos pos[RT_HID_POS_SLOTS];    /* id 0x02 */
} rt_hid_input;

typedef struct rt_hid_ident {
	uint8_t version;                  /* RT_HID_PROTOCOL_VERSION (>= 1) */
	uint8_t kind;                     /* RT_HID_KIND_SUIT or RT_HID_KIND_TRACKER */
	uint8_t nodes;                    /* body nodes the device has (<= 64) */
	uint8_t anchors;                  /* anchors it ranges to (<= 16) */
	uint16_t max_rate_hz;             /* highest report rate */
	char model[RT_HID_MODEL_LEN + 1]; /* printable ASCII, NUL-terminated */
} rt_hid_ident;

typedef struct rt_hid_config {
	uint16_t rate_hz; /* frame rate; 0: the device's default */
	int streaming;    /* 1: input reports on */
} rt_hid_config;

/* Input reports. parse_input takes either kind (the ID decides), the
 * others only their own. */
int rt_hid_parse_input(const uint8_t *buf, size_t len, rt_hid_input *out, char *why, size_t whylen);
int rt_hid_pack_input(const rt_hid_input *in, uint8_t out[RT_HID_REPORT_LEN], char *why,
                      size_t whylen);

/* Feature 0x03. A version above 1 is accepted (a later revision may use the
 * reserved bytes, which are then not checked). */
int rt_hid_parse_ident(const uint8_t *buf, size_t len, rt_hid_ident *out, char *why, size_t whylen);
int rt_hid_pack_ident(const rt_hid_ident *in, uint8_t out[RT_HID_REPORT_LEN], char *why,
                      size_t whylen);

/* Feature 0x04. */
int rt_hid_parse_config(const uint8_t *buf, size_t len, rt_hid_config *out, char *why,
                        size_t whylen);
int rt_hid_pack_config(const rt_hid_config *in, uint8_t out[RT_HID_REPORT_LEN], char *why,
                       size_t whylen);

/* Little-endian field access, for emulators that build reports by hand. */
static inline void rt_hid_put16(uint8_t *p, uint16_t v)
{
	p[0] = (uint8_t)v;
	p[1] = (uint8_t)(v >> 8);
}
static inline void rt_hid_put32(uint8_t *p, uint32_t v)
{
	rt_hid_put16(p, (uint16_t)v);
	rt_hid_put16(p + 2, (uint16_t)(v >> 16));
}
static inline uint16_t rt_hid_get16(const uint8_t *p)
{
	return (uint16_t)(p[0] | (uint16_t)p[1] << 8);
}
static inline uint32_t rt_hid_get32(const uint8_t *p)
{
	return (uint32_t)rt_hid_get16(p) | (uint32_t)rt_hid_get16(p + 2) << 16;
}

#endif
