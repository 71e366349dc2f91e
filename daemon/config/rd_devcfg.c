#include "rd_devcfg.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rd_parse.h"

/* Retargetd__V1__Units: METRES 0, CENTIMETRES 1, MILLIMETRES 2, INCHES 3,
 * CMU 4 (proto/retarget.proto; rd_stream_local checks the range). */
static const struct {
	const char *name, *alias, *alias2;
	double metres;
} units_tab[] = {
    {"m", "metres", "meters", 1.0},
    {"cm", "centimetres", "centimeters", 0.01},
    {"mm", "millimetres", "millimeters", 0.001},
    {"in", "inches", "inch", 0.0254},
    {"cmu", "cmu", "cmu", 0.0254 / 0.45},
};
#define NUNITS ((int)(sizeof units_tab / sizeof units_tab[0]))

int rd_units_parse(const char *s)
{
	for (int i = 0; s && i < NUNITS; i++)
		if (!strcmp(s, units_tab[i].name) || !strcmp(s, units_tab[i].alias) ||
		    !strcmp(s, units_tab[i].alias2))
			return i;
	return -1;
}

double rd_units_metres(int u)
{
	return u >= 0 && u < NUNITS ? units_tab[u].metres : 0;
}

const char *rd_units_name(int u)
{
	return u >= 0 && u < NUNITS ? units_tab[u].name : "?";
}

const char *rd_device_stream(const rd_device_def *d)
{
	return d->stream[0] ? d->stream : d->name;
}

void rd_devcfg_defaults(rd_devices_cfg *c)
{
	memset(c, 0, sizeof *c);
	c->enabled = 1;
	c->rescan_ms = 1000;
}

static int fail(char *msg, size_t cap, const char *fmt, ...) __attribute__((format(printf, 3, 4)));
static int fail(char *msg, size_t cap, const char *fmt, ...)
{
	va_list ap;
	va_start(ap, fmt);
	vsnprintf(msg, cap, fmt, ap);
	va_end(ap);
	return -1;
}

static int yesno(const char *v)
{
	if (!strcmp(v, "yes") || !strcmp(v, "true") || !strcmp(v, "1") || !strcmp(v, "on"))
		return 1;
	if (!strcmp(v, "no") || !strcmp(v, "false") || !strcmp(v, "0") || !strcmp(v, "off"))
		return 0;
	return -1;
}

/* "1209:7650": exactly 1..4 hex digits each side. */
static int parse_match(const char *v, uint16_t *vid, uint16_t *pid)
{
	const char *colon = strchr(v, ':');
	if (!colon)
		return -1;
	const char *parts[2] = {v, colon + 1};
	size_t lens[2] = {(size_t)(colon - v), strlen(colon + 1)};
	unsigned long out[2];
	for (int i = 0; i < 2; i++) {
		if (lens[i] < 1 || lens[i] > 4)
			return -1;
		for (size_t k = 0; k < lens[i]; k++)
			if (!strchr("0123456789abcdefABCDEF", parts[i][k]))
				return -1;
		out[i] = strtoul(parts[i], NULL, 16);
	}
	*vid = (uint16_t)out[0];
	*pid = (uint16_t)out[1];
	return 0;
}

static int printable(const char *s)
{
	for (; *s; s++)
		if ((unsigned char)*s < 0x20 || *s == 0x7f)
			return 0;
	return 1;
}

static int copy_checked(char *dst, size_t cap, const char *v)
{
	if (strlen(v) >= cap)
		return -1;
	snprintf(dst, cap, "%s", v);
	return 0;
}

int rd_devcfg_key(rd_devices_cfg *c, const char *section, const char *k, const char *v, char *msg,
                  size_t cap)
{
	long l;
	if (!strcmp(section, "devices")) {
		if (!strcmp(k, "enabled")) {
			int y = yesno(v);
			if (y < 0)
				return fail(msg, cap, "[devices] enabled: '%s' is not yes or no",
				            v);
			c->enabled = y;
		} else if (!strcmp(k, "rescan_ms")) {
			if (rd_parse_long(v, 100, 600000, &l))
				return fail(
				    msg, cap,
				    "[devices] rescan_ms: '%s' is not an integer in 100..600000",
				    v);
			c->rescan_ms = (int)l;
		} else {
			return fail(msg, cap, "[devices]: unknown key '%s' (enabled, rescan_ms)",
			            k);
		}
		return 0;
	}
	/* "device NAME" */
	const char *name = section + 7;
	while (*name == ' ')
		name++;
	size_t nl = strlen(name);
	if (!nl || nl >= RD_DEV_NAME_LEN || !printable(name))
		return fail(msg, cap,
		            "[%s]: device name empty, not printable or longer than 63 bytes",
		            section);
	rd_device_def *d = NULL;
	for (int i = 0; i < c->ndevices && !d; i++)
		if (!strcmp(c->dev[i].name, name))
			d = &c->dev[i];
	if (!d) {
		if (c->ndevices >= RD_MAX_DEVICES)
			return fail(msg, cap, "[%s]: more than %d [device] sections", section,
			            RD_MAX_DEVICES);
		d = &c->dev[c->ndevices++];
		memset(d, 0, sizeof *d);
		snprintf(d->name, sizeof d->name, "%s", name);
		d->units = -1;
	}
	if (!strcmp(k, "match")) {
		if (parse_match(v, &d->vid, &d->pid))
			return fail(msg, cap,
			            "[%s] match: '%s' is not VID:PID in hex (e.g. 1209:7650)",
			            section, v);
		d->has_match = 1;
	} else if (!strcmp(k, "serial")) {
		if (!*v || !printable(v) || copy_checked(d->serial, sizeof d->serial, v))
			return fail(msg, cap,
			            "[%s] serial: '%s' is empty, not printable or too long",
			            section, v);
	} else if (!strcmp(k, "stream")) {
		if (!*v || !printable(v) || copy_checked(d->stream, sizeof d->stream, v))
			return fail(
			    msg, cap,
			    "[%s] stream: '%s' is not a stream name (1..63 printable bytes)",
			    section, v);
	} else if (!strcmp(k, "skeleton")) {
		if (!*v || copy_checked(d->skeleton, sizeof d->skeleton, v))
			return fail(msg, cap, "[%s] skeleton: path empty or too long", section);
	} else if (!strcmp(k, "units")) {
		d->units = rd_units_parse(v);
		if (d->units < 0)
			return fail(msg, cap, "[%s] units: '%s' is not m, cm, mm, in or cmu",
			            section, v);
	} else if (!strcmp(k, "up")) {
		if (!strcmp(v, "y") || !strcmp(v, "Y"))
			d->up_z = 0;
		else if (!strcmp(v, "z") || !strcmp(v, "Z"))
			d->up_z = 1;
		else
			return fail(msg, cap, "[%s] up: '%s' is not y or z", section, v);
	} else if (!strcmp(k, "nodes")) {
		if (!*v || copy_checked(d->nodes, sizeof d->nodes, v))
			return fail(msg, cap, "[%s] nodes: empty or longer than %d bytes", section,
			            RD_DEV_NODES_LEN - 1);
	} else if (!strcmp(k, "anchors")) {
		if (!*v || copy_checked(d->anchors, sizeof d->anchors, v))
			return fail(msg, cap, "[%s] anchors: empty or longer than %d bytes",
			            section, RD_DEV_ANCHORS_LEN - 1);
	} else if (!strcmp(k, "rate_hz")) {
		if (rd_parse_long(v, 0, 65535, &l))
			return fail(msg, cap, "[%s] rate_hz: '%s' is not an integer in 0..65535",
			            section, v);
		d->rate_hz = (int)l;
	} else {
		return fail(msg, cap,
		            "[%s]: unknown key '%s' (match, serial, stream, skeleton, units, up, "
		            "nodes, anchors, rate_hz)",
		            section, k);
	}
	return 0;
}

int rd_devcfg_check(const rd_devices_cfg *c, rt_err *err)
{
	for (int i = 0; i < c->ndevices; i++) {
		const rd_device_def *d = &c->dev[i];
		if (!d->has_match)
			return rt_err_set(
			    err, RT_ERR_PARSE,
			    "[device %s]: no match = VID:PID (e.g. match = 1209:7650)", d->name);
		if (!d->skeleton[0])
			return rt_err_set(err, RT_ERR_PARSE,
			                  "[device %s]: no skeleton = WEARER.bvh (the skeleton of "
			                  "the person wearing the device)",
			                  d->name);
		if (d->units < 0)
			return rt_err_set(
			    err, RT_ERR_PARSE,
			    "[device %s]: no units = (m, cm, mm, in or cmu: the units "
			    "of %s)",
			    d->name, d->skeleton);
		for (int k = 0; k < i; k++)
			if (!strcmp(rd_device_stream(&c->dev[k]), rd_device_stream(d)))
				return rt_err_set(
				    err, RT_ERR_PARSE,
				    "[device %s]: stream '%s' is already fed by [device "
				    "%s]",
				    d->name, rd_device_stream(d), c->dev[k].name);
	}
	return 0;
}
