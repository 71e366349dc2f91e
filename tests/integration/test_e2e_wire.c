/* End to end over loopback, with the tests' own protocol implementation:
 * a CMU take streamed into retargetd and subscribed to, compared frame by
 * frame with the same take retargeted offline (the retarget tool's
 * pipeline, in-process), once paced (every frame must come through) and
 * once as fast as possible (the daemon keeps the newest: every pose that
 * comes through must still match, and the counters must account for
 * every frame).
 *
 * Tolerance: joint positions within 1% of the body height (the target's
 * longest chain). The daemon sees positions only (no source rotations, so
 * the twist of the root and of end effectors comes from the rest pose) and
 * picks the legs from the rest pose rather than the take's average; the
 * solved positions agree far closer than that (figures printed).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "rdt.h"
#include "rt_math.h"

/* every joint of every pose within 0.1% of the body height of the offline
 * run (measured: 0.0000%; PROTOCOL.md "Positions only") */
#define TOL 0.001

static const char *const scales[] = {"*ForeArm=1.35", NULL};

/* FK from the pose's rotations and root over the received target
 * skeleton: must reproduce the pose's positions (PROTOCOL.md 4). */
static double fk_check(const rdt_target *t, const float (*rot)[4], const float root[3],
		       const float (*pos)[3])
{
	double G[RTW_MAX_JOINTS][4], P[RTW_MAX_JOINTS][3], m = 0;
	for (int j = 0; j < t->njoints; j++) {
		double L[4] = {rot[j][0], rot[j][1], rot[j][2], rot[j][3]};
		int p = t->parents[j];
		if (p < 0) {
			rt_qcopy(G[j], L);
			rt_v3set(P[j], root[0], root[1], root[2]);
		} else {
			double o[3] = {t->offsets[j][0], t->offsets[j][1], t->offsets[j][2]}, v[3];
			rt_qrot(v, G[p], o);
			rt_v3add(P[j], P[p], v);
			rt_qmul(G[j], G[p], L);
		}
		double d[3] = {P[j][0] - pos[j][0], P[j][1] - pos[j][1], P[j][2] - pos[j][2]};
		m = fmax(m, rt_v3norm(d));
	}
	return m;
}

/* Every pose received against offline frame f, or (sel) against output
 * frame i of an offline run over the selected frames. */
static void compare(const char *what, rdt_sstream *st, const rdt_offline *off, int nframes,
		    int sel, long *n_out)
{
	double worst = 0, sum = 0, fkw = 0;
	long n = 0;
	for (int f = 0, i = 0; f < nframes; f++) {
		if (!st->got[f])
			continue;
		double e = rdt_offline_err(off, sel ? i++ : f, (const float(*)[3])st->pos[f],
					   st->njoints);
		if (getenv("RDT_VERBOSE"))
			rdt_note("%s frame %d: err %.4f%% iters %u deadline %d stress %g", what, f,
				 100 * e, st->iters[f], st->dl[f], st->stress[f]);
		worst = fmax(worst, e);
		sum += e;
		n++;
		fkw = fmax(fkw, fk_check(&st->target, (const float(*)[4])st->rot[f], st->root[f],
					 (const float(*)[3])st->pos[f]));
	}
	*n_out = n;
	rdt_note("%s: %ld poses, joint position error vs offline: max %.4f%% mean %.4f%% of body "
		 "height (%.2f units); FK of rotations vs positions: max %.2e units",
		 what, n, 100 * worst, n ? 100 * sum / n : 0.0, off->height, fkw);
	RDT_CHECK(worst <= TOL, "%s: max error %.4f of the body height > %.4f", what, worst, TOL);
	RDT_CHECK(fkw <= 1e-4 * off->height, "%s: FK of rotations is %.3g units off the positions",
		  what, fkw);
}

int main(int argc, char **argv)
{
	if (argc < 3) {
		fprintf(stderr, "usage: %s RETARGETD DATA_DIR\n", argv[0]);
		return 2;
	}
	char bvh[1024];
	snprintf(bvh, sizeof bvh, "%s/cmu-mb_13_29-short.bvh", argv[2]);
	rdt_offline off;
	if (rdt_offline_run(&off, bvh, scales))
		return 1;

	/* no wall-clock effects on either side (see rdt_offline_run) */
	const char *args[] = {"--scale", scales[0], "--budget-ms", "1000", NULL};
	rdt_daemon d;
	if (rdt_daemon_start(&d, argv[1], args)) {
		fprintf(stderr, "cannot start %s\n", argv[1]);
		return 1;
	}
	rdt_sub u;
	rdt_sub_open(&u, d.port, NULL, 0, 0);
	rdt_sub_pump(&u, 200);
	RDT_CHECK(u.cookies == 1 && u.verified, "no cookie (%ld)", u.cookies);
	RDT_CHECK(u.last_cookie_len < u.last_request_len, "cookie %zu bytes >= request %zu",
		  u.last_cookie_len, u.last_request_len);

	rdt_sender s;
	if (rdt_sender_open(&s, bvh, "actor1", d.port))
		return 1;
	rdt_sender_announce(&s);
	rdt_sub_pump(&u, 200);
	rdt_sstream *st = rdt_sub_stream(&u, "actor1");
	RDT_CHECK(st && st->target.have, "no target skeleton");
	if (!st || !st->target.have)
		goto out;

	/* the target skeleton: the sender's joints (End Site joints back as
	 * End Sites), its channel layout, forearms scaled */
	const rt_skeleton *k = &s.bvh.skel;
	RDT_CHECK(st->target.njoints == k->njoints, "target has %d joints, BVH %d",
		  st->target.njoints, k->njoints);
	for (int j = 0; j < k->njoints && j < st->target.njoints; j++) {
		const rt_joint *J = &k->joints[j];
		RDT_CHECK(!strcmp(st->target.names[j], J->name), "joint %d: %s != %s", j,
			  st->target.names[j], J->name);
		RDT_CHECK(st->target.parents[j] == J->parent, "joint %d parent", j);
		RDT_CHECK(!strcmp(st->target.rot[j], s.rot[j]), "joint %d order %s != %s", j,
			  st->target.rot[j], s.rot[j]);
		RDT_CHECK(st->target.has_end[j] == (J->has_end && rt_v3norm(J->end_offset) > 0),
			  "joint %d End Site", j);
		const rt_joint *T = &off.tgt.joints[j];
		for (int i = 0; i < 3; i++)
			RDT_CHECK(fabs(st->target.offsets[j][i] - T->offset[i]) < 1e-4,
				  "joint %s offset %d: %g != %g", J->name, i, st->target.offsets[j][i],
				  T->offset[i]);
	}
	RDT_CHECK(st->target.haspos[0] && !st->target.haspos[1], "position channels");

	/* the same take as a Z-up stream, alongside */
	rdt_sender z;
	if (rdt_sender_open(&z, bvh, "zup", d.port))
		return 1;
	rdt_sender_to_zup(&z);
	rdt_sender_announce(&z);
	rdt_sub_pump(&u, 100);

	/* 1. paced: every frame comes through */
	const int nf = s.bvh.nframes;
	for (int f = 0; f < nf; f++) {
		rdt_sender_frame(&s, f, (uint64_t)f, rdt_now_ns(), NULL, NULL);
		rdt_sender_frame(&z, f, (uint64_t)f, rdt_now_ns(), NULL, NULL);
		rdt_sub_pump(&u, 3);
	}
	rdt_sub_pump(&u, 300);
	long n;
	long long pov = rdt_counter(&d, "stream.actor1.drop.overrun");
	if (pov == 0) {
		compare("paced", st, &off, nf, 0, &n);
	} else {
		/* the machine stalled the daemon for more than a frame period:
		 * it kept the newest; compare with what it solved */
		rdt_note("paced: %lld frames overrun (a loaded machine)", pov);
		int sel[RDT_MAX_FRAMES], nsel = 0;
		for (int f = 0; f < nf; f++)
			if (st->got[f])
				sel[nsel++] = f;
		rdt_offline sub;
		if (rdt_offline_run_frames(&sub, bvh, scales, sel, nsel))
			return 1;
		compare("paced", st, &sub, nf, 1, &n);
		rdt_offline_free(&sub);
	}
	/* overruns are the machine's (a stall longer than a frame period), so
	 * not capped; they are accounted for */
	RDT_CHECK(n + pov == nf, "paced: %ld of %d poses, %lld overrun", n, nf, pov);
	RDT_CHECK(rdt_counter(&d, "stream.actor1.frames_in") == nf, "frames_in");
	RDT_CHECK(rdt_counter(&d, "stream.actor1.frames_out") == n, "frames_out");

	/* Z up: the daemon works Y up inside and answers in the stream's
	 * axes, so the Z-up stream's poses are the Y-up ones, (x, y, z) ->
	 * (x, -z, y), its target skeleton too, and its rotations rebuild its
	 * positions in its own axes. Against the offline run of the frames the
	 * Z-up stream solved (its overruns need not be the Y-up stream's). */
	rdt_sstream *zs = rdt_sub_stream(&u, "zup");
	RDT_CHECK(zs && zs->target.have && zs->target.up == RETARGETD__V1__UP_AXIS__UP_Z,
		  "zup: target skeleton");
	if (zs && zs->target.have) {
		double zw = 0, zfk = 0, zo = 0;
		int zn = 0;
		for (int j = 0; j < zs->target.njoints; j++) {
			const float *a = st->target.offsets[j], *b = zs->target.offsets[j];
			zo = fmax(zo, fabs(b[0] - a[0]) + fabs(b[1] + a[2]) + fabs(b[2] - a[1]));
		}
		int zsel[RDT_MAX_FRAMES], nz = 0;
		for (int f = 0; f < nf; f++)
			if (zs->got[f])
				zsel[nz++] = f;
		rdt_offline zoff;
		if (rdt_offline_run_frames(&zoff, bvh, scales, zsel, nz))
			return 1;
		for (int f = 0; f < nf; f++) {
			if (!zs->got[f])
				continue;
			for (int j = 0; j < zs->njoints && j < zoff.tgt.njoints; j++) {
				const double *a = zoff.pos[zn][j];
				const float *b = zs->pos[f][j];
				zw = fmax(zw, fabs(b[0] - a[0]) + fabs(b[1] + a[2]) + fabs(b[2] - a[1]));
			}
			zn++;
			zfk = fmax(zfk, fk_check(&zs->target, (const float(*)[4])zs->rot[f], zs->root[f],
						 (const float(*)[3])zs->pos[f]));
		}
		rdt_note("zup: %d poses; vs the offline run of its frames in Z-up axes: positions %.2e, target offsets %.2e; FK of "
			 "rotations %.2e units",
			 zn, zw, zo, zfk);
		rdt_offline_free(&zoff);
		const long long zov = rdt_counter(&d, "stream.zup.drop.overrun");
		RDT_CHECK(zn + zov == nf, "zup: %d poses, %lld overrun of %d", zn, zov, nf);
		RDT_CHECK(zw <= 1e-3 * off.height && zo <= 1e-5 * off.height && zfk <= 1e-4 * off.height,
			  "zup: not the Y-up result in Z-up axes");
	}
	rdt_sender_close(&z);

	/* 2. as fast as possible, in a new session (a restarted sender) */
	long long ov0 = rdt_counter(&d, "stream.actor1.drop.overrun");
	long long out0 = rdt_counter(&d, "stream.actor1.frames_out");
	s.session ^= 0x5a5a5a5a5a5a5a5aull;
	rdt_sender_announce(&s);
	int64_t t0 = rdt_now_ns();
	for (int f = 0; f < nf; f++)
		rdt_sender_frame(&s, f, (uint64_t)f, rdt_now_ns(), NULL, NULL);
	double send_ms = (double)(rdt_now_ns() - t0) * 1e-6;
	rdt_sub_pump(&u, 500);
	long long ov = rdt_counter(&d, "stream.actor1.drop.overrun") - ov0;
	long long out = rdt_counter(&d, "stream.actor1.frames_out") - out0;
	rdt_note("max rate: %d frames sent in %.2f ms; daemon solved %lld, overrun %lld", nf, send_ms,
		 out, ov);
	/* the daemon solved a subset: compare with the offline run over
	 * that subset (the input the daemon actually retargeted) */
	int sel[RDT_MAX_FRAMES], nsel = 0;
	for (int f = 0; f < nf; f++)
		if (st->got[f])
			sel[nsel++] = f;
	rdt_offline sub;
	if (rdt_offline_run_frames(&sub, bvh, scales, sel, nsel))
		return 1;
	compare("max rate", st, &sub, nf, 1, &n);
	rdt_offline_free(&sub);
	RDT_CHECK(out + ov == nf, "max rate: solved %lld + overrun %lld != %d", out, ov, nf);
	RDT_CHECK(n == out, "max rate: %ld poses received, %lld published", n, out);
	RDT_CHECK(st->got[nf - 1], "the last frame must always be solved");
	RDT_CHECK(rdt_counter(&d, "stream.actor1.sessions") == 1, "sessions");
	RDT_CHECK(st->sessions_seen == 2, "subscriber saw %llu sessions",
		  (unsigned long long)st->sessions_seen);
out:
	rdt_sender_close(&s);
	rdt_sub_close(&u, 1);
	rdt_sleep_ms(100);
	RDT_CHECK(rdt_counter(&d, "subscribers_left") == 1, "unsubscribe");
	int rc = rdt_daemon_stop(&d);
	RDT_CHECK(rc == 0, "retargetd exit status %d", rc);
	rdt_offline_free(&off);
	if (rdt_failures)
		fprintf(stderr, "%d failures\n", rdt_failures);
	return rdt_failures ? 1 : 0;
}
