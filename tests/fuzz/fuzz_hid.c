/* libFuzzer target: the HID sensor reports (proto/rt_hid.c). Every report
 * kind is parsed; one that parses is packed again and must give the same
 * 63 bytes after its ID for the fields the format defines (HID.md: a
 * parsed report packs back to what was received, reserved bytes being
 * zero), and parse again to the same values. */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rt_hid.h"

static void die(const char *what)
{
	fprintf(stderr, "fuzz_hid: invariant broken: %s\n", what);
	abort();
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
	char why[128];
	uint8_t out[RT_HID_REPORT_LEN];

	rt_hid_input in, in2;
	memset(&in, 0, sizeof in);
	if (rt_hid_parse_input(data, size, &in, why, sizeof why) == 0) {
		if (rt_hid_pack_input(&in, out, why, sizeof why) < 0)
			die("a parsed input report does not pack");
		memset(&in2, 0, sizeof in2);
		if (rt_hid_parse_input(out, sizeof out, &in2, why, sizeof why))
			die("a packed input report does not parse");
		if (in.id != in2.id || in.seq != in2.seq || in.time_us != in2.time_us ||
		    in.flags != in2.flags || in.n != in2.n)
			die("input report header changed");
		for (int i = 0; i < in.n; i++)
			if (in.id == RT_HID_ID_DIST
				    ? memcmp(&in.dist[i], &in2.dist[i], sizeof in.dist[i])
				    : memcmp(&in.pos[i], &in2.pos[i], sizeof in.pos[i]))
				die("input report slot changed");
		/* every other byte must be zero to parse: so it packs back
		 * to exactly what came */
		if (size == RT_HID_REPORT_LEN && memcmp(out, data, size))
			die("input report does not pack back to its bytes");
	}
	rt_hid_ident id, id2;
	memset(&id, 0, sizeof id);
	if (rt_hid_parse_ident(data, size, &id, why, sizeof why) == 0) {
		if (rt_hid_pack_ident(&id, out, why, sizeof why) < 0)
			die("a parsed ident does not pack");
		memset(&id2, 0, sizeof id2);
		if (rt_hid_parse_ident(out, sizeof out, &id2, why, sizeof why) ||
		    id.version != id2.version || id.kind != id2.kind || id.nodes != id2.nodes ||
		    id.anchors != id2.anchors || id.max_rate_hz != id2.max_rate_hz ||
		    strcmp(id.model, id2.model))
			die("ident changed");
		/* version 1: the reserved bytes are checked, so exact */
		if (id.version == 1 && size == RT_HID_REPORT_LEN && memcmp(out, data, size))
			die("ident does not pack back to its bytes");
	}
	rt_hid_config c, c2;
	memset(&c, 0, sizeof c);
	if (rt_hid_parse_config(data, size, &c, why, sizeof why) == 0) {
		if (rt_hid_pack_config(&c, out, why, sizeof why) < 0)
			die("a parsed config does not pack");
		memset(&c2, 0, sizeof c2);
		if (rt_hid_parse_config(out, sizeof out, &c2, why, sizeof why) ||
		    c.rate_hz != c2.rate_hz || c.streaming != c2.streaming)
			die("config changed");
		if (size == RT_HID_REPORT_LEN && memcmp(out, data, size))
			die("config does not pack back to its bytes");
	}
	return 0;
}
