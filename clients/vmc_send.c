/* retarget-send --vmc: a BVH take as a VMC Performer (proto/VMC.md).
 *
 * The take's skeleton is mapped to the humanoid (rt_humanoid_guess: a VRM
 * avatar's BVH, the CMU families, Mixamo, VRoid, Bandai, ...); every frame
 * goes out as one OSC bundle built with liblo: /VMC/Ext/Root/Pos "root"
 * (the origin), /VMC/Ext/Bone/Pos for each humanoid bone (Unity's name,
 * Unity's axes, metres, local to its humanoid parent; the rotation is
 * relative to the BVH's rest, which is taken as the T-pose), /VMC/Ext/OK 1
 * and /VMC/Ext/T. The same conventions as the daemon's VMC out
 * (daemon/outputs/rd_out_vmc.c).
 */
#include "vmc_send.h"

#include <lo/lo.h>
#include <stdio.h>
#include <string.h>

#include "rt_avatar.h"
#include "rt_math.h"

void vmc_unity_name(int b, char *out, size_t cap)
{
	const char *v = rt_hb_name(b);
	static const struct {
		const char *vrm, *unity;
	} thumb[] = {
	    {"leftThumbMetacarpal", "LeftThumbProximal"},
	    {"leftThumbProximal", "LeftThumbIntermediate"},
	    {"rightThumbMetacarpal", "RightThumbProximal"},
	    {"rightThumbProximal", "RightThumbIntermediate"},
	};
	for (size_t i = 0; i < sizeof thumb / sizeof thumb[0]; i++)
		if (!strcmp(v, thumb[i].vrm)) {
			snprintf(out, cap, "%s", thumb[i].unity);
			return;
		}
	snprintf(out, cap, "%s", v);
	if (out[0] >= 'a' && out[0] <= 'z')
		out[0] = (char)(out[0] - 'a' + 'A');
}

int vmc_perf_open(vmc_perf *p, const rt_skeleton *s, double m_per_unit, const char *host,
                  const char *port, const char *name, char *err, size_t ecap)
{
	memset(p, 0, sizeof *p);
	rt_humanoid_map hm;
	rt_err e;
	if (rt_humanoid_guess(s, NULL, name, &hm, &e)) {
		snprintf(err, ecap, "%s", e.msg);
		return -1;
	}
	p->s = s;
	p->to_m = m_per_unit;
	double rest[RT_MAX_JOINTS][3];
	int bone_of[RT_MAX_JOINTS];
	for (int j = 0; j < s->njoints; j++) {
		const rt_joint *J = &s->joints[j];
		bone_of[j] = -1;
		for (int i = 0; i < 3; i++)
			rest[j][i] = (J->parent >= 0 ? rest[J->parent][i] : 0) + J->offset[i];
	}
	for (int b = 0; b < RT_HB_COUNT; b++)
		if (hm.joint[b] >= 0)
			bone_of[hm.joint[b]] = b;
	const int l = hm.joint[RT_HB_LEFT_UPPER_LEG], r = hm.joint[RT_HB_RIGHT_UPPER_LEG];
	p->mirror_x = l >= 0 && r >= 0 ? rest[l][0] > rest[r][0] : 1;
	for (int b = 0; b < RT_HB_COUNT; b++) {
		const int j = hm.joint[b];
		if (j < 0)
			continue;
		int q = s->joints[j].parent;
		while (q >= 0 && bone_of[q] < 0)
			q = s->joints[q].parent;
		if (b != RT_HB_HIPS && q < 0)
			continue;
		const int k = p->nbones++;
		vmc_unity_name(b, p->name[k], sizeof p->name[k]);
		p->joint[k] = j;
		p->pjoint[k] = b == RT_HB_HIPS ? -1 : q;
		for (int i = 0; i < 3; i++)
			p->rest_off[k][i] = q >= 0 && b != RT_HB_HIPS ? rest[j][i] - rest[q][i] : 0;
	}
	p->addr = lo_address_new(host[0] ? host : "127.0.0.1", port);
	if (!p->addr) {
		snprintf(err, ecap, "cannot make an OSC address of %s:%s", host, port);
		return -1;
	}
	return 0;
}

static void to_unity(const vmc_perf *p, const double v[3], float o[3])
{
	o[0] = (float)(p->mirror_x ? -v[0] : v[0]);
	o[1] = (float)v[1];
	o[2] = (float)(p->mirror_x ? v[2] : -v[2]);
}

static void rot_unity(const vmc_perf *p, const double q[4], float o[4])
{
	o[0] = (float)(p->mirror_x ? q[1] : -q[1]);
	o[1] = (float)-q[2];
	o[2] = (float)(p->mirror_x ? -q[3] : q[3]);
	o[3] = (float)q[0];
}

static lo_message pos_msg(const char *name, const float p[3], const float q[4])
{
	lo_message m = lo_message_new();
	if (!m)
		return NULL;
	lo_message_add_string(m, name);
	for (int i = 0; i < 3; i++)
		lo_message_add_float(m, p[i]);
	for (int i = 0; i < 4; i++)
		lo_message_add_float(m, q[i]);
	return m;
}

int vmc_perf_send(vmc_perf *p, const double *frame, double t, char *err, size_t ecap)
{
	static double gp[RT_MAX_JOINTS][3], gr[RT_MAX_JOINTS][4];
	rt_skel_fk(p->s, frame, gp, gr, NULL);
	lo_bundle b = lo_bundle_new(LO_TT_IMMEDIATE);
	if (!b) {
		snprintf(err, ecap, "out of memory");
		return -1;
	}
	const float zero[3] = {0, 0, 0}, ident[4] = {0, 0, 0, 1};
	int rc = lo_bundle_add_message(b, "/VMC/Ext/Root/Pos", pos_msg("root", zero, ident));
	for (int k = 0; k < p->nbones && !rc; k++) {
		const int j = p->joint[k], pj = p->pjoint[k];
		double q[4], v[3];
		if (pj < 0) {
			for (int i = 0; i < 3; i++)
				v[i] = gp[j][i] * p->to_m;
			memcpy(q, gr[j], sizeof q);
		} else {
			for (int i = 0; i < 3; i++)
				v[i] = p->rest_off[k][i] * p->to_m;
			double c[4];
			rt_qconj(c, gr[pj]);
			rt_qmul(q, c, gr[j]);
		}
		float fp[3], fq[4];
		to_unity(p, v, fp);
		rot_unity(p, q, fq);
		lo_message m = pos_msg(p->name[k], fp, fq);
		rc = m ? lo_bundle_add_message(b, "/VMC/Ext/Bone/Pos", m) : -1;
	}
	lo_message ok = lo_message_new(), tm = lo_message_new();
	if (ok) {
		lo_message_add_int32(ok, 1);
		rc |= lo_bundle_add_message(b, "/VMC/Ext/OK", ok);
	}
	if (tm) {
		lo_message_add_float(tm, (float)t);
		rc |= lo_bundle_add_message(b, "/VMC/Ext/T", tm);
	}
	if (rc || !ok || !tm) {
		lo_bundle_free_recursive(b);
		snprintf(err, ecap, "liblo could not build the bundle");
		return -1;
	}
	int sent = lo_send_bundle(p->addr, b);
	lo_bundle_free_recursive(b);
	if (sent < 0) {
		snprintf(err, ecap, "send: %s", lo_address_errstr(p->addr));
		return -1;
	}
	p->bundles++;
	return 0;
}

void vmc_perf_close(vmc_perf *p)
{
	if (p->addr)
		lo_address_free(p->addr);
	p->addr = NULL;
}
