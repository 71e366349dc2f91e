/* retargetd: the configuration of sensor devices (rd_device.c).
 *
 *   [devices]         enabled = yes|no   device support (read at start)
 *                     rescan_ms = N      rescan period when there are no
 *                                        hot-plug events (no udevd)
 *   [device NAME]     match = VID:PID (hex), serial, stream, skeleton,
 *                     units, up, nodes, anchors, rate_hz
 *
 * This part only checks the form of each value; the skeleton file, the
 * node names and the anchors are checked when the daemon loads them
 * (rd_devices_prepare), at start and on SIGHUP, so a typo is an error
 * there and never a device silently ignored.
 */
#ifndef RD_DEVCFG_H
#define RD_DEVCFG_H

#include <stddef.h>
#include <stdint.h>

#include "rt_error.h"

#define RD_MAX_DEVICES     16   /* [device NAME] sections */
#define RD_DEV_NAME_LEN    64   /* = RD_NAME_LEN */
#define RD_DEV_PATH_LEN    1024 /* = RD_PATH_LEN */
#define RD_DEV_SERIAL_LEN  128
#define RD_DEV_NODES_LEN   2048
#define RD_DEV_ANCHORS_LEN 1024

typedef struct rd_device_def {
	char name[RD_DEV_NAME_LEN];
	int has_match;
	uint16_t vid, pid;
	char serial[RD_DEV_SERIAL_LEN];   /* "": any serial */
	char stream[RD_DEV_NAME_LEN];     /* "": the section's name */
	char skeleton[RD_DEV_PATH_LEN];   /* the wearer (BVH HIERARCHY) */
	int units;                        /* Retargetd__V1__Units; -1: not given */
	int up_z;                         /* the skeleton file is Z up */
	char nodes[RD_DEV_NODES_LEN];     /* "": the default layout's nodes */
	char anchors[RD_DEV_ANCHORS_LEN]; /* "": none; metres, Y up */
	int rate_hz;                      /* 0: leave the device's rate alone */
} rd_device_def;

typedef struct rd_devices_cfg {
	int enabled;   /* 1 (default): open the devices configured */
	int rescan_ms; /* 1000 */
	int ndevices;
	rd_device_def dev[RD_MAX_DEVICES];
} rd_devices_cfg;

void rd_devcfg_defaults(rd_devices_cfg *c);

/* One key of section "devices" or "device NAME". 0, or -1 with one line
 * in msg ("[device suit1] match: '12:zz' is not VID:PID in hex"). */
int rd_devcfg_key(rd_devices_cfg *c, const char *section, const char *key, const char *value,
                  char *msg, size_t cap);

/* Once the whole file is read: every section has match, skeleton and
 * units; no two sections feed one stream. */
int rd_devcfg_check(const rd_devices_cfg *c, rt_err *err);

/* "m", "cm", "mm", "in", "cmu" (and "metres", "centimetres", ...): the
 * Retargetd__V1__Units value, or -1; and metres per unit of each. */
int rd_units_parse(const char *s);
double rd_units_metres(int units);
const char *rd_units_name(int units);

/* The stream a section feeds (its stream key, or its name). */
const char *rd_device_stream(const rd_device_def *d);

#endif
