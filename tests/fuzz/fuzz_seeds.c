/* Writes the seed corpora of the wire, client and HID fuzz targets from
 * real data: a CMU take (tests/data) announced, streamed and retargeted
 * as the daemon and retarget-send would put it on the wire (split into
 * datagrams by rtw_split), every other message kind, and HID reports of
 * each kind packed by rt_hid.
 *
 *   fuzz_seeds TAKE.bvh OUTDIR    (writes OUTDIR/wire, OUTDIR/client,
 *                                  OUTDIR/hid; they must exist)
 *
 * A wire / client seed is a sequence of datagrams, each preceded by its
 * length as 2 bytes little endian.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rt_bvh.h"
#include "rt_hid.h"
#include "rt_skeleton.h"
#include "rt_wire.h"

typedef struct seq {
	uint8_t buf[1 << 16];
	size_t n;
} seq;

static int add(void *ctx, const uint8_t *d, size_t n)
{
	seq *s = ctx;
	if (s->n + 2 + n > sizeof s->buf)
		return 0;
	s->buf[s->n++] = (uint8_t)n;
	s->buf[s->n++] = (uint8_t)(n >> 8);
	memcpy(s->buf + s->n, d, n);
	s->n += n;
	return 0;
}

static void save(const char *dir, const char *sub, const char *name, const void *d, size_t n)
{
	char path[4096];
	snprintf(path, sizeof path, "%s/%s/%s", dir, sub, name);
	FILE *f = fopen(path, "wb");
	if (!f || fwrite(d, 1, n, f) != n || fclose(f)) {
		perror(path);
		exit(1);
	}
}

static void split(const rtw_packet *p, seq *s)
{
	if (rtw_split(p, add, s)) {
		fprintf(stderr, "fuzz_seeds: rtw_split failed\n");
		exit(1);
	}
}

int main(int argc, char **argv)
{
	if (argc != 3) {
		fprintf(stderr, "usage: fuzz_seeds TAKE.bvh OUTDIR\n");
		return 2;
	}
	static rt_bvh b;
	rt_err err;
	if (rt_bvh_load(argv[1], &b, &err)) {
		fprintf(stderr, "fuzz_seeds: %s\n", err.msg);
		return 1;
	}
	const rt_skeleton *sk = &b.skel;
	int nj = sk->njoints;
	static Retargetd__V1__Joint j[RT_MAX_JOINTS];
	static Retargetd__V1__Joint *jp[RT_MAX_JOINTS];
	static char *names[RT_MAX_JOINTS], *order[RT_MAX_JOINTS], orders[RT_MAX_JOINTS][4];
	static const char *cnames[RT_MAX_JOINTS];
	static protobuf_c_boolean haspos[RT_MAX_JOINTS], hasend[RT_MAX_JOINTS];
	static int parents[RT_MAX_JOINTS];
	static float off[RT_MAX_JOINTS][3], endoff[RT_MAX_JOINTS * 3];
	for (int i = 0; i < nj; i++) {
		const rt_joint *J = &sk->joints[i];
		retargetd__v1__joint__init(&j[i]);
		names[i] = (char *)J->name;
		cnames[i] = J->name;
		j[i].name = names[i];
		j[i].parent = parents[i] = J->parent;
		j[i].ox = off[i][0] = (float)J->offset[0];
		j[i].oy = off[i][1] = (float)J->offset[1];
		j[i].oz = off[i][2] = (float)J->offset[2];
		jp[i] = &j[i];
		int o = 0;
		haspos[i] = 0;
		for (int k = 0; k < J->nchan; k++) {
			if (J->chan[k] <= RT_CH_ZPOS)
				haspos[i] = 1;
			else
				orders[i][o++] = (char)('X' + J->chan[k] - RT_CH_XROT);
		}
		orders[i][o] = 0;
		order[i] = orders[i];
		hasend[i] = J->has_end;
		for (int k = 0; k < 3; k++)
			endoff[3 * i + k] = (float)J->end_offset[k];
	}
	uint32_t hash = rtw_skeleton_hash(nj, cnames, parents, (const float(*)[3])off);
	const uint64_t session = 0x1234567890abcdefull;
	static float anchors[6] = {0, 0, 0, 300, 0, 0};

	static seq s_ann, s_frames, s_target, s_pose, s_dist, s_misc, s_client, s_all;
	rtw_packet pk;

	Retargetd__V1__Announce an = RETARGETD__V1__ANNOUNCE__INIT;
	an.stream = "cmu";
	an.session = session;
	an.units = RETARGETD__V1__UNITS__UNITS_CMU;
	an.n_joints = (size_t)nj;
	an.joints = jp;
	an.skeleton_hash = hash;
	an.frame_time = (float)b.frame_time;
	an.n_rotation_order = (size_t)nj;
	an.rotation_order = order;
	an.n_has_position = (size_t)nj;
	an.has_position = haspos;
	an.n_anchors = 6;
	an.anchors = anchors;
	rtw_packet_init(&pk);
	pk.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE;
	pk.announce = &an;
	split(&pk, &s_ann);
	split(&pk, &s_all);

	/* three frames of the take: FK positions */
	static double pos[RT_MAX_JOINTS][3];
	static float fpos[RT_MAX_JOINTS * 3];
	Retargetd__V1__Frame fr = RETARGETD__V1__FRAME__INIT;
	for (int f = 0; f < 3 && f < b.nframes; f++) {
		rt_skel_fk(sk, b.motion + (size_t)f * (size_t)sk->nchannels, pos, NULL, NULL);
		for (int i = 0; i < nj; i++)
			for (int k = 0; k < 3; k++)
				fpos[3 * i + k] = (float)pos[i][k];
		fr.stream = "cmu";
		fr.session = session;
		fr.sequence = (uint64_t)f + 1;
		fr.capture_ns = 1000000000ll + f * 8333333ll;
		fr.n_positions = (size_t)nj * 3;
		fr.positions = fpos;
		fr.skeleton_hash = hash;
		rtw_packet_init(&pk);
		pk.body_case = RETARGETD__V1__PACKET__BODY_FRAME;
		pk.frame = &fr;
		split(&pk, &s_frames);
		split(&pk, &s_all);
	}

	Retargetd__V1__TargetSkeleton tg = RETARGETD__V1__TARGET_SKELETON__INIT;
	tg.stream = "cmu";
	tg.skeleton_hash = hash;
	tg.units = RETARGETD__V1__UNITS__UNITS_CMU;
	tg.n_joints = (size_t)nj;
	tg.joints = jp;
	tg.n_rotation_order = (size_t)nj;
	tg.rotation_order = order;
	tg.n_has_position = (size_t)nj;
	tg.has_position = haspos;
	tg.frame_time = (float)b.frame_time;
	tg.n_has_end = (size_t)nj;
	tg.has_end = hasend;
	tg.n_end_offsets = (size_t)nj * 3;
	tg.end_offsets = endoff;
	rtw_packet_init(&pk);
	pk.body_case = RETARGETD__V1__PACKET__BODY_TARGET;
	pk.target = &tg;
	split(&pk, &s_target);

	static float rot[RT_MAX_JOINTS * 4];
	for (int i = 0; i < nj; i++) {
		rot[4 * i] = cosf(0.1f * (float)i);
		rot[4 * i + 2] = sinf(0.1f * (float)i);
	}
	Retargetd__V1__SolverFigures sf = RETARGETD__V1__SOLVER_FIGURES__INIT;
	sf.iterations = 7;
	sf.stress = 0.01f;
	sf.solve_us = 150;
	sf.converged = 1;
	Retargetd__V1__Pose po = RETARGETD__V1__POSE__INIT;
	po.stream = "cmu";
	po.skeleton_hash = hash;
	po.sequence = 1;
	po.capture_ns = 1000000000ll;
	po.receive_ns = 1000100000ll;
	po.publish_ns = 1000300000ll;
	po.root_x = fpos[0];
	po.root_y = fpos[1];
	po.root_z = fpos[2];
	po.n_rotations = (size_t)nj * 4;
	po.rotations = rot;
	po.n_positions = (size_t)nj * 3;
	po.positions = fpos;
	po.solver = &sf;
	po.session = session;
	rtw_packet_init(&pk);
	pk.body_case = RETARGETD__V1__PACKET__BODY_POSE;
	pk.pose = &po;
	split(&pk, &s_pose);

	/* distances between the first joints and to the two anchors */
	static uint32_t na[64], nb[64];
	static float dist[64], conf[64];
	size_t np = 0;
	for (int i = 0; i < nj && np + 2 <= 64; i += 2) {
		na[np] = (uint32_t)i;
		nb[np] = (uint32_t)(i + 1 < nj ? i + 1 : 0);
		dist[np] = 10.0f + (float)i;
		conf[np++] = 1;
		na[np] = (uint32_t)i;
		nb[np] = RTW_ANCHOR_NODE + (uint32_t)(i % 2);
		dist[np] = 100.0f + (float)i;
		conf[np++] = 0.5f;
	}
	Retargetd__V1__DistanceFrame df = RETARGETD__V1__DISTANCE_FRAME__INIT;
	df.stream = "cmu";
	df.session = session;
	df.sequence = 1;
	df.skeleton_hash = hash;
	df.n_node_a = df.n_node_b = df.n_distance = df.n_confidence = np;
	df.node_a = na;
	df.node_b = nb;
	df.distance = dist;
	df.confidence = conf;
	rtw_packet_init(&pk);
	pk.body_case = RETARGETD__V1__PACKET__BODY_DISTANCES;
	pk.distances = &df;
	split(&pk, &s_dist);

	/* the small kinds, one datagram each */
	static char *subs[2] = {"cmu", "other"};
	static uint8_t zeros[64];
	Retargetd__V1__Subscribe su = RETARGETD__V1__SUBSCRIBE__INIT;
	su.n_streams = 2;
	su.streams = subs;
	su.content = 3;
	su.client_version = 1;
	su.padding.data = zeros;
	su.padding.len = 40;
	Retargetd__V1__Unsubscribe un = RETARGETD__V1__UNSUBSCRIBE__INIT;
	un.cookie = 0xfeedull;
	Retargetd__V1__Cookie ck = RETARGETD__V1__COOKIE__INIT;
	ck.cookie = 0xfeedull;
	ck.heartbeat_ms = 3000;
	Retargetd__V1__AnnounceRequest ar = RETARGETD__V1__ANNOUNCE_REQUEST__INIT;
	ar.stream = "cmu";
	Retargetd__V1__Error er = RETARGETD__V1__ERROR__INIT;
	er.code = RETARGETD__V1__ERROR__CODE__UNKNOWN_STREAM;
	er.message = "unknown stream 'x'";
	rtw_packet_init(&pk);
	pk.body_case = RETARGETD__V1__PACKET__BODY_SUBSCRIBE;
	pk.subscribe = &su;
	split(&pk, &s_misc);
	pk.body_case = RETARGETD__V1__PACKET__BODY_UNSUBSCRIBE;
	pk.unsubscribe = &un;
	split(&pk, &s_misc);
	pk.body_case = RETARGETD__V1__PACKET__BODY_COOKIE;
	pk.cookie = &ck;
	split(&pk, &s_misc);
	split(&pk, &s_client);
	pk.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE_REQUEST;
	pk.announce_request = &ar;
	split(&pk, &s_misc);
	pk.body_case = RETARGETD__V1__PACKET__BODY_ERROR;
	pk.error = &er;
	split(&pk, &s_misc);

	/* the client: cookie, target skeleton, a pose of it, an error */
	pk.body_case = RETARGETD__V1__PACKET__BODY_TARGET;
	pk.target = &tg;
	split(&pk, &s_client);
	pk.body_case = RETARGETD__V1__PACKET__BODY_POSE;
	pk.pose = &po;
	split(&pk, &s_client);
	po.sequence = 2;
	split(&pk, &s_client);
	pk.body_case = RETARGETD__V1__PACKET__BODY_ERROR;
	pk.error = &er;
	split(&pk, &s_client);

	const char *out = argv[2];
	save(out, "wire", "announce", s_ann.buf, s_ann.n);
	save(out, "wire", "frames", s_frames.buf, s_frames.n);
	save(out, "wire", "announce-frames", s_all.buf, s_all.n);
	save(out, "wire", "target", s_target.buf, s_target.n);
	save(out, "wire", "pose", s_pose.buf, s_pose.n);
	save(out, "wire", "distances", s_dist.buf, s_dist.n);
	save(out, "wire", "small-kinds", s_misc.buf, s_misc.n);
	save(out, "client", "session", s_client.buf, s_client.n);
	save(out, "client", "target", s_target.buf, s_target.n);
	save(out, "client", "pose", s_pose.buf, s_pose.n);
	save(out, "client", "small-kinds", s_misc.buf, s_misc.n);

	/* HID: a distance report, a position report, an ident, a config */
	uint8_t r[RT_HID_REPORT_LEN];
	char why[128];
	rt_hid_input in;
	memset(&in, 0, sizeof in);
	in.id = RT_HID_ID_DIST;
	in.seq = 7;
	in.time_us = 123456;
	in.n = RT_HID_DIST_SLOTS;
	for (int k = 0; k < in.n; k++) {
		in.dist[k].a = (uint8_t)k;
		in.dist[k].b = (uint8_t)(k % 2 ? k + 1 : RT_HID_ANCHOR_BASE + k % 4);
		in.dist[k].mm = (uint16_t)(300 + 10 * k);
		in.dist[k].conf = 200;
	}
	if (rt_hid_pack_input(&in, r, why, sizeof why) < 0)
		return fprintf(stderr, "fuzz_seeds: %s\n", why), 1;
	save(out, "hid", "dist", r, sizeof r);
	memset(&in, 0, sizeof in);
	in.id = RT_HID_ID_POS;
	in.seq = 8;
	in.flags = RT_HID_FLAG_LAST;
	in.n = RT_HID_POS_SLOTS;
	for (int k = 0; k < in.n; k++) {
		in.pos[k].node = (uint8_t)(k * 3);
		in.pos[k].x = (int16_t)(-100 * k);
		in.pos[k].y = (int16_t)(1000 + k);
		in.pos[k].z = (int16_t)(7 * k);
	}
	if (rt_hid_pack_input(&in, r, why, sizeof why) < 0)
		return fprintf(stderr, "fuzz_seeds: %s\n", why), 1;
	save(out, "hid", "pos", r, sizeof r);
	rt_hid_ident id;
	memset(&id, 0, sizeof id);
	id.version = 1;
	id.kind = RT_HID_KIND_SUIT;
	id.nodes = 17;
	id.anchors = 4;
	id.max_rate_hz = 240;
	snprintf(id.model, sizeof id.model, "retargetd test suit");
	if (rt_hid_pack_ident(&id, r, why, sizeof why) < 0)
		return fprintf(stderr, "fuzz_seeds: %s\n", why), 1;
	save(out, "hid", "ident", r, sizeof r);
	rt_hid_config cf = {120, 1};
	if (rt_hid_pack_config(&cf, r, why, sizeof why) < 0)
		return fprintf(stderr, "fuzz_seeds: %s\n", why), 1;
	save(out, "hid", "config", r, sizeof r);
	rt_bvh_free(&b);
	return 0;
}
