/* suit-record: a sensor-suit recording for the device emulators, made from a
 * real captured take on the host.
 *
 *   suit-record TAKE.bvh OUT.rec [--every K] [--noise-mm S] [--dropout P]
 *               [--units-per-m U] [--anchors SPEC] [--seed N]
 *
 * The default suit layout (rt_suit.h: 17 nodes, all pairs) is put on the
 * take's skeleton; each K-th frame's true distances (forward kinematics),
 * with N(0, S^2) noise and dropouts, are packed into 64-byte distance input
 * reports (the HID format of proto/HID.md: 11 measurements a report, node id
 * = the layout's node index, anchors 0x80 + k, millimetres, confidence 255)
 * and written one after another; the last report of a frame carries the
 * end-of-frame flag. The emulators restamp sequence and time as they play.
 * Prints the frame, report and node counts.
 */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rt_bvh.h"
#include "rt_suit.h"
#include "rt_hid.h"

static void usage(void)
{
	fprintf(stderr, "usage: suit-record TAKE.bvh OUT.rec [--every K] [--noise-mm S] "
			"[--dropout P] [--units-per-m U] [--anchors SPEC] [--seed N]\n");
	exit(2);
}

int main(int argc, char **argv)
{
	const char *in = NULL, *out = NULL, *anchors = NULL;
	int every = 2;
	double noise_mm = 2, dropout = 0, upm = 1 / 0.056444; /* CMU units */
	unsigned long long seed = 1;
	for (int i = 1; i < argc; i++) {
		const char *a = argv[i];
		const char *v = i + 1 < argc ? argv[i + 1] : NULL;
		if (a[0] != '-') {
			if (!in)
				in = a;
			else if (!out)
				out = a;
			else
				usage();
			continue;
		}
		if (!v)
			usage();
		i++;
		if (!strcmp(a, "--every"))
			every = atoi(v);
		else if (!strcmp(a, "--noise-mm"))
			noise_mm = atof(v);
		else if (!strcmp(a, "--dropout"))
			dropout = atof(v);
		else if (!strcmp(a, "--units-per-m"))
			upm = atof(v);
		else if (!strcmp(a, "--anchors"))
			anchors = v;
		else if (!strcmp(a, "--seed"))
			seed = strtoull(v, NULL, 0);
		else
			usage();
	}
	if (!in || !out || every < 1 || upm <= 0)
		usage();

	rt_err err;
	static rt_bvh take;
	static rt_suit suit;
	if (rt_bvh_load(in, &take, &err) < 0 ||
	    rt_suit_layout(&suit, &take.skel, "default", &err) < 0 ||
	    (anchors && rt_suit_anchors(&suit, anchors, upm, &err) < 0)) {
		fprintf(stderr, "suit-record: %s\n", err.msg);
		return 1;
	}
	FILE *f = fopen(out, "wb");
	if (!f) {
		fprintf(stderr, "suit-record: %s: %s\n", out, strerror(errno));
		return 1;
	}
	static double pos[RT_MAX_JOINTS][3];
	static rt_dist_meas meas[RT_SUIT_MAX_MEAS];
	static rt_hid_dist dist[RT_SUIT_MAX_MEAS];
	rt_suit_rng rng;
	rt_suit_rng_seed(&rng, seed);
	long nframes = 0, nreports = 0;
	const double mm_per_unit = 1000.0 / upm;
	for (int fr = 0; fr < take.nframes; fr += every) {
		rt_skel_fk(&take.skel, take.motion + (size_t)fr * take.skel.nchannels, pos,
			   NULL, NULL);
		int n = rt_suit_measure(&suit, (const double(*)[3])pos, noise_mm / mm_per_unit,
					dropout, &rng, meas, RT_SUIT_MAX_MEAS);
		int k = 0;
		for (int i = 0; i < n; i++) {
			int a = rt_suit_node_of(&suit, meas[i].a);
			int b = RT_IS_ANCHOR_NODE(meas[i].b)
					? RT_HID_ANCHOR_BASE + RT_ANCHOR_INDEX(meas[i].b)
					: rt_suit_node_of(&suit, meas[i].b);
			long mm = lround(meas[i].d * mm_per_unit);
			if (a < 0 || b < 0 || meas[i].conf <= 0)
				continue;
			dist[k].a = (uint8_t)a;
			dist[k].b = (uint8_t)b;
			dist[k].mm = (uint16_t)(mm < 0 ? 0 : mm > 65535 ? 65535 : mm);
			dist[k].conf = (uint8_t)lround(meas[i].conf * 255);
			k++;
		}
		/* one frame: ceil(k / 11) reports (at least one), the last flagged */
		int nrep = k ? (k + RT_HID_DIST_SLOTS - 1) / RT_HID_DIST_SLOTS : 1;
		for (int r = 0; r < nrep; r++) {
			rt_hid_input in = {.id = RT_HID_ID_DIST,
					   .seq = (uint16_t)nframes,
					   .time_us = (uint32_t)(fr * take.frame_time * 1e6),
					   .flags = r == nrep - 1 ? RT_HID_FLAG_LAST : 0};
			in.n = k - r * RT_HID_DIST_SLOTS;
			if (in.n > RT_HID_DIST_SLOTS)
				in.n = RT_HID_DIST_SLOTS;
			memcpy(in.dist, dist + r * RT_HID_DIST_SLOTS, sizeof(rt_hid_dist) * (size_t)in.n);
			uint8_t rep[RT_HID_REPORT_LEN];
			char why[200];
			if (rt_hid_pack_input(&in, rep, why, sizeof why) != RT_HID_REPORT_LEN) {
				fprintf(stderr, "suit-record: frame %d: %s\n", fr, why);
				return 1;
			}
			if (fwrite(rep, sizeof rep, 1, f) != 1) {
				fprintf(stderr, "suit-record: %s: write failed\n", out);
				return 1;
			}
		}
		nreports += nrep;
		nframes++;
	}
	if (fclose(f)) {
		fprintf(stderr, "suit-record: %s: %s\n", out, strerror(errno));
		return 1;
	}
	printf("suit-record: %s: %ld frames at %.1f Hz, %ld reports, %d nodes, %d pairs, %d anchors\n",
	       out, nframes, 1 / (take.frame_time * every), nreports, suit.nnodes, suit.npairs,
	       suit.nanchors);
	rt_bvh_free(&take);
	return 0;
}
