/* retargetd core: VRM / glTF avatars as targets (see rt_avatar.h). */
#include "rt_avatar.h"

#include <jansson.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "rt_bvh.h"
#include "rt_math.h"

/* ------------------------------------------------------ humanoid bones */

static const char *const hb_names[RT_HB_COUNT] = {
	"hips", "spine", "chest", "upperChest", "neck", "head", "leftEye", "rightEye", "jaw",
	"leftUpperLeg", "leftLowerLeg", "leftFoot", "leftToes",
	"rightUpperLeg", "rightLowerLeg", "rightFoot", "rightToes",
	"leftShoulder", "leftUpperArm", "leftLowerArm", "leftHand",
	"rightShoulder", "rightUpperArm", "rightLowerArm", "rightHand",
	"leftThumbMetacarpal", "leftThumbProximal", "leftThumbDistal",
	"leftIndexProximal", "leftIndexIntermediate", "leftIndexDistal",
	"leftMiddleProximal", "leftMiddleIntermediate", "leftMiddleDistal",
	"leftRingProximal", "leftRingIntermediate", "leftRingDistal",
	"leftLittleProximal", "leftLittleIntermediate", "leftLittleDistal",
	"rightThumbMetacarpal", "rightThumbProximal", "rightThumbDistal",
	"rightIndexProximal", "rightIndexIntermediate", "rightIndexDistal",
	"rightMiddleProximal", "rightMiddleIntermediate", "rightMiddleDistal",
	"rightRingProximal", "rightRingIntermediate", "rightRingDistal",
	"rightLittleProximal", "rightLittleIntermediate", "rightLittleDistal",
};

const char *rt_hb_name(int b) { return b >= 0 && b < RT_HB_COUNT ? hb_names[b] : "?"; }

int rt_hb_find(const char *name)
{
	for (int b = 0; b < RT_HB_COUNT; b++)
		if (!strcasecmp(hb_names[b], name))
			return b;
	return -1;
}

int rt_hb_required(int b)
{
	switch (b) {
	case RT_HB_HIPS:
	case RT_HB_SPINE:
	case RT_HB_HEAD:
	case RT_HB_LEFT_UPPER_LEG:
	case RT_HB_LEFT_LOWER_LEG:
	case RT_HB_LEFT_FOOT:
	case RT_HB_RIGHT_UPPER_LEG:
	case RT_HB_RIGHT_LOWER_LEG:
	case RT_HB_RIGHT_FOOT:
	case RT_HB_LEFT_UPPER_ARM:
	case RT_HB_LEFT_LOWER_ARM:
	case RT_HB_LEFT_HAND:
	case RT_HB_RIGHT_UPPER_ARM:
	case RT_HB_RIGHT_LOWER_ARM:
	case RT_HB_RIGHT_HAND: return 1;
	default: return 0;
	}
}

/* VRM 0.x (and Unity) thumbs are one joint further out than VRM 1.0's. */
static int hb_find_vrm0(const char *name)
{
	static const char *const old[][2] = {
		{"leftThumbProximal", "leftThumbMetacarpal"},
		{"leftThumbIntermediate", "leftThumbProximal"},
		{"rightThumbProximal", "rightThumbMetacarpal"},
		{"rightThumbIntermediate", "rightThumbProximal"},
	};
	for (size_t i = 0; i < sizeof old / sizeof old[0]; i++)
		if (!strcasecmp(name, old[i][0]))
			return rt_hb_find(old[i][1]);
	return rt_hb_find(name);
}

/* ---------------------------------------------------- source families */

/* Each family: the names that identify it, the token that turns a left
 * name into the right one ('^' anchors it at the start), and its
 * left/centre bones as "bone=Name|Alternative ...". Names are compared
 * without case and without a namespace prefix ("mixamorig:"). */
typedef struct family {
	const char *name;
	const char *sig;
	const char *ltok, *rtok;
	const char *table;
} family;

static const family families[] = {
	{"cmu-mb", "LeftUpLeg LeftForeArm Neck1", "Left", "Right",
	 "hips=Hips spine=Spine chest=Spine1 neck=Neck1 head=Head leftUpperLeg=LeftUpLeg "
	 "leftLowerLeg=LeftLeg leftFoot=LeftFoot leftToes=LeftToeBase leftShoulder=LeftShoulder "
	 "leftUpperArm=LeftArm leftLowerArm=LeftForeArm leftHand=LeftHand"},
	{"cmu-3dsmax", "LeftHip LeftKnee LeftElbow LeftWrist", "Left", "Right",
	 "hips=Hips spine=Chest chest=Chest2 neck=Neck head=Head leftUpperLeg=LeftHip "
	 "leftLowerLeg=LeftKnee leftFoot=LeftAnkle leftToes=LeftToe leftShoulder=LeftCollar "
	 "leftUpperArm=LeftShoulder leftLowerArm=LeftElbow leftHand=LeftWrist"},
	{"cmu-daz", "lThigh lShin lForeArm", "^l", "r",
	 "hips=hip spine=abdomen chest=chest neck=neck head=head leftUpperLeg=lThigh "
	 "leftLowerLeg=lShin leftFoot=lFoot leftShoulder=lCollar leftUpperArm=lShldr "
	 "leftLowerArm=lForeArm leftHand=lHand"},
	{"bandai", "UpperLeg_L LowerArm_L", "_L", "_R",
	 "hips=Hips spine=Spine chest=Chest neck=Neck head=Head leftUpperLeg=UpperLeg_L "
	 "leftLowerLeg=LowerLeg_L leftFoot=Foot_L leftToes=Toes_L leftShoulder=Shoulder_L "
	 "leftUpperArm=UpperArm_L leftLowerArm=LowerArm_L leftHand=Hand_L"},
	{"mixamo", "LeftUpLeg LeftForeArm", "Left", "Right",
	 "hips=Hips spine=Spine chest=Spine1 upperChest=Spine2 neck=Neck head=Head "
	 "leftUpperLeg=LeftUpLeg leftLowerLeg=LeftLeg leftFoot=LeftFoot leftToes=LeftToeBase "
	 "leftShoulder=LeftShoulder leftUpperArm=LeftArm leftLowerArm=LeftForeArm "
	 "leftHand=LeftHand leftThumbMetacarpal=LeftHandThumb1 leftThumbProximal=LeftHandThumb2 "
	 "leftThumbDistal=LeftHandThumb3 leftIndexProximal=LeftHandIndex1 "
	 "leftIndexIntermediate=LeftHandIndex2 leftIndexDistal=LeftHandIndex3 "
	 "leftMiddleProximal=LeftHandMiddle1 leftMiddleIntermediate=LeftHandMiddle2 "
	 "leftMiddleDistal=LeftHandMiddle3 leftRingProximal=LeftHandRing1 "
	 "leftRingIntermediate=LeftHandRing2 leftRingDistal=LeftHandRing3 "
	 "leftLittleProximal=LeftHandPinky1 leftLittleIntermediate=LeftHandPinky2 "
	 "leftLittleDistal=LeftHandPinky3"},
	{"vroid", "J_Bip_C_Hips J_Bip_L_UpperLeg", "_L_", "_R_",
	 "hips=J_Bip_C_Hips spine=J_Bip_C_Spine chest=J_Bip_C_Chest "
	 "upperChest=J_Bip_C_UpperChest neck=J_Bip_C_Neck head=J_Bip_C_Head "
	 "leftUpperLeg=J_Bip_L_UpperLeg leftLowerLeg=J_Bip_L_LowerLeg leftFoot=J_Bip_L_Foot "
	 "leftToes=J_Bip_L_ToeBase leftShoulder=J_Bip_L_Shoulder leftUpperArm=J_Bip_L_UpperArm "
	 "leftLowerArm=J_Bip_L_LowerArm leftHand=J_Bip_L_Hand"},
	/* VRM / Unity HumanBodyBones names: every bone by its own name */
	{"vrm", "LeftUpperLeg LeftLowerArm", NULL, NULL, NULL},
};
#define NFAMILIES (sizeof families / sizeof families[0])

static const char *strip_ns(const char *s)
{
	const char *p = s;
	for (const char *c = s; *c; c++)
		if (*c == ':' || *c == '|')
			p = c + 1;
	return p;
}

static int find_name(int n, const char *const *names, const char *want)
{
	for (int i = 0; i < n; i++)
		if (!strcasecmp(strip_ns(names[i]), want))
			return i;
	return -1;
}

/* Mirror a left name into out (left token replaced by the right one). */
static void mirror(const family *f, const char *in, char *out, size_t cap)
{
	int anchored = f->ltok[0] == '^';
	const char *lt = f->ltok + anchored;
	size_t ll = strlen(lt);
	const char *at = NULL;
	if (anchored)
		at = strncmp(in, lt, ll) ? NULL : in;
	else
		at = strstr(in, lt);
	if (!at) {
		snprintf(out, cap, "%s", in);
		return;
	}
	snprintf(out, cap, "%.*s%s%s", (int)(at - in), in, f->rtok, at + ll);
}

/* Apply family f to the names: fills joint[] (-1 where absent). Returns the
 * number of bones found. */
static int apply_family(const family *f, int n, const char *const *names, int joint[RT_HB_COUNT])
{
	for (int b = 0; b < RT_HB_COUNT; b++)
		joint[b] = -1;
	int found = 0;
	if (!f->table) {
		int unity = find_name(n, names, "LeftThumbIntermediate") >= 0 ||
			    find_name(n, names, "RightThumbIntermediate") >= 0;
		for (int i = 0; i < n; i++) {
			const char *s = strip_ns(names[i]);
			int b = unity ? hb_find_vrm0(s) : rt_hb_find(s);
			if (b >= 0 && joint[b] < 0) {
				joint[b] = i;
				found++;
			}
		}
		return found;
	}
	const char *p = f->table;
	while (*p) {
		while (*p == ' ')
			p++;
		const char *eq = strchr(p, '=');
		if (!eq)
			break;
		const char *end = strchr(eq, ' ');
		if (!end)
			end = eq + strlen(eq);
		char bone[64], alts[160];
		snprintf(bone, sizeof bone, "%.*s", (int)(eq - p), p);
		snprintf(alts, sizeof alts, "%.*s", (int)(end - eq - 1), eq + 1);
		for (int side = 0; side < 2; side++) {
			char bn[80];
			if (side == 1) {
				if (strncmp(bone, "left", 4))
					break;
				snprintf(bn, sizeof bn, "right%s", bone + 4);
			} else {
				snprintf(bn, sizeof bn, "%s", bone);
			}
			int b = rt_hb_find(bn);
			if (b < 0 || joint[b] >= 0)
				continue;
			char *save = NULL, buf[160];
			snprintf(buf, sizeof buf, "%s", alts);
			for (char *t = strtok_r(buf, "|", &save); t; t = strtok_r(NULL, "|", &save)) {
				char nm[96];
				if (side == 1)
					mirror(f, t, nm, sizeof nm);
				else
					snprintf(nm, sizeof nm, "%s", t);
				int j = find_name(n, names, nm);
				if (j >= 0) {
					joint[b] = j;
					found++;
					break;
				}
			}
		}
		p = end;
	}
	return found;
}

static int sig_ok(const family *f, int n, const char *const *names)
{
	char buf[128];
	snprintf(buf, sizeof buf, "%s", f->sig);
	char *save = NULL;
	for (char *t = strtok_r(buf, " ", &save); t; t = strtok_r(NULL, " ", &save))
		if (find_name(n, names, t) < 0)
			return 0;
	return 1;
}

static int count_required(const int joint[RT_HB_COUNT])
{
	int r = 0;
	for (int b = 0; b < RT_HB_COUNT; b++)
		r += rt_hb_required(b) && joint[b] >= 0;
	return r;
}

static int guess(int n, const char *const *names, const rt_namemap *m, const char *name,
		 rt_humanoid_map *hm, rt_err *err)
{
	memset(hm, 0, sizeof *hm);
	int best = -1, best_req = -1, best_found = -1;
	int joint[RT_HB_COUNT];
	/* a family whose signature names are all there first; any family
	 * when none is */
	for (int pass = 0; pass < 2 && best < 0; pass++)
		for (size_t f = 0; f < NFAMILIES; f++) {
			if (pass == 0 && !sig_ok(&families[f], n, names))
				continue;
			int found = apply_family(&families[f], n, names, joint);
			int req = count_required(joint);
			/* signatures are in order of specificity (CMU mb's Neck1
			 * before Mixamo's names, which mb shares): the first one
			 * that holds wins; without one, the most bones found */
			if (found > 0 && (req > best_req || (req == best_req && found > best_found))) {
				best = (int)f;
				best_req = req;
				best_found = found;
				if (pass == 0)
					break;
			}
		}
	if (best >= 0) {
		apply_family(&families[best], n, names, hm->joint);
		snprintf(hm->family, sizeof hm->family, "%s", families[best].name);
	} else {
		for (int b = 0; b < RT_HB_COUNT; b++)
			hm->joint[b] = -1;
		snprintf(hm->family, sizeof hm->family, "none");
	}
	if (m) {
		for (int i = 0; i < m->n; i++) {
			int b = rt_hb_find(m->tgt[i]);
			if (b < 0)
				return rt_err_set(err, RT_ERR_MISMATCH,
						  "%s: map: '%s' is not a VRM humanoid bone name", name,
						  m->tgt[i]);
			if (!strcmp(m->src[i], "-")) {
				hm->joint[b] = -1;
				continue;
			}
			int j = find_name(n, names, m->src[i]);
			for (int k = 0; k < n; k++) /* an exact name first */
				if (!strcmp(names[k], m->src[i]))
					j = k;
			if (j < 0)
				return rt_err_set(err, RT_ERR_MISMATCH,
						  "%s: map: the source has no joint '%s' (for %s)", name,
						  m->src[i], m->tgt[i]);
			for (int c = 0; c < RT_HB_COUNT; c++)
				if (c != b && hm->joint[c] == j)
					hm->joint[c] = -1; /* the map moves it */
			hm->joint[b] = j;
		}
		if (best < 0)
			snprintf(hm->family, sizeof hm->family, "map");
	}
	for (int b = 0; b < RT_HB_COUNT; b++)
		for (int c = b + 1; c < RT_HB_COUNT; c++)
			if (hm->joint[b] >= 0 && hm->joint[b] == hm->joint[c])
				return rt_err_set(err, RT_ERR_MISMATCH,
						  "%s: joint '%s' is both %s and %s", name,
						  names[hm->joint[b]], hb_names[b], hb_names[c]);
	char missing[RT_ERR_LEN / 2];
	size_t len = 0;
	missing[0] = 0;
	int nmiss = 0;
	for (int b = 0; b < RT_HB_COUNT; b++)
		if (rt_hb_required(b) && hm->joint[b] < 0) {
			int w = snprintf(missing + len, sizeof missing - len, "%s%s", nmiss ? ", " : "",
					 hb_names[b]);
			if (w > 0 && (size_t)w < sizeof missing - len)
				len += (size_t)w;
			nmiss++;
		}
	if (nmiss)
		return rt_err_set(err, RT_ERR_MISMATCH,
				  "%s: cannot find the humanoid bone%s %s (skeleton family: %s); "
				  "give --map with 'SOURCE BONE' lines",
				  name, nmiss > 1 ? "s" : "", missing, hm->family);
	return 0;
}

int rt_humanoid_guess_names(int n, const char *const *names, const char *name,
			    rt_humanoid_map *hm, rt_err *err)
{
	return guess(n, names, NULL, name, hm, err);
}

int rt_humanoid_guess(const rt_skeleton *s, const rt_namemap *m, const char *name,
		      rt_humanoid_map *hm, rt_err *err)
{
	const char *names[RT_MAX_JOINTS];
	for (int j = 0; j < s->njoints; j++)
		names[j] = s->joints[j].name;
	return guess(s->njoints, names, m, name, hm, err);
}

/* --------------------------------------------------------------- avatar */

static int vrm_bones(const rt_gltf *g, rt_avatar *a, rt_err *err)
{
	const char *path = g->path;
	json_t *ext = json_object_get((json_t *)g->json, "extensions");
	json_t *v1 = ext ? json_object_get(ext, "VRMC_vrm") : NULL;
	json_t *v0 = ext ? json_object_get(ext, "VRM") : NULL;
	for (int b = 0; b < RT_HB_COUNT; b++)
		a->node[b] = -1;
	if (!v1 && !v0) {
		/* plain glTF: the node names */
		const char **names = malloc(sizeof *names * (size_t)(g->nnodes ? g->nnodes : 1));
		if (!names)
			return rt_err_set(err, RT_ERR_NOMEM, "%s: out of memory", path);
		for (int i = 0; i < g->nnodes; i++)
			names[i] = g->nodes[i].name;
		rt_humanoid_map hm;
		int rc = rt_humanoid_guess_names(g->nnodes, names, path, &hm, err);
		free(names);
		if (rc)
			return rc;
		a->vrm = -1;
		snprintf(a->family, sizeof a->family, "%s", hm.family);
		memcpy(a->node, hm.joint, sizeof a->node);
		return 0;
	}
	json_t *hum = json_object_get(v1 ? v1 : v0, "humanoid");
	json_t *hb = hum ? json_object_get(hum, "humanBones") : NULL;
	const char *ex = v1 ? "VRMC_vrm" : "VRM";
	a->vrm = v1 ? 1 : 0;
	if (v1 ? !json_is_object(hb) : !json_is_array(hb))
		return rt_err_set(err, RT_ERR_PARSE, "%s: extensions.%s.humanoid.humanBones is %s",
				  path, ex, hb ? (v1 ? "not an object" : "not an array") : "missing");
	size_t nb = v1 ? json_object_size(hb) : json_array_size(hb);
	if (nb > 4 * RT_HB_COUNT)
		return rt_err_set(err, RT_ERR_LIMIT, "%s: %zu humanoid bones (there are %d)", path,
				  nb, RT_HB_COUNT);
	const char *key;
	json_t *val;
	size_t idx = 0;
	void *it = v1 ? json_object_iter(hb) : NULL;
	for (;;) {
		const char *bname;
		json_t *node;
		if (v1) {
			if (!it)
				break;
			key = json_object_iter_key(it);
			val = json_object_iter_value(it);
			it = json_object_iter_next(hb, it);
			bname = key;
			node = json_is_object(val) ? json_object_get(val, "node") : NULL;
		} else {
			if (idx >= nb)
				break;
			val = json_array_get(hb, idx++);
			json_t *bn = json_is_object(val) ? json_object_get(val, "bone") : NULL;
			if (!json_is_string(bn))
				return rt_err_set(err, RT_ERR_PARSE,
						  "%s: %s humanBones[%zu] has no \"bone\" name", path, ex,
						  idx - 1);
			bname = json_string_value(bn);
			node = json_object_get(val, "node");
		}
		int b = v1 ? rt_hb_find(bname) : hb_find_vrm0(bname);
		if (b < 0)
			return rt_err_set(err, RT_ERR_PARSE, "%s: %s: '%s' is not a humanoid bone",
					  path, ex, bname);
		if (!json_is_integer(node))
			return rt_err_set(err, RT_ERR_PARSE, "%s: %s: bone %s has no integer node",
					  path, ex, bname);
		json_int_t ni = json_integer_value(node);
		if (ni < 0 || ni >= g->nnodes)
			return rt_err_set(err, RT_ERR_PARSE,
					  "%s: %s: bone %s points at node %lld, past the %d nodes", path,
					  ex, bname, (long long)ni, g->nnodes);
		if (a->node[b] >= 0)
			return rt_err_set(err, RT_ERR_PARSE, "%s: %s: bone %s is given twice", path,
					  ex, bname);
		for (int c = 0; c < RT_HB_COUNT; c++)
			if (a->node[c] == (int)ni)
				return rt_err_set(err, RT_ERR_PARSE,
						  "%s: %s: bones %s and %s are the same node %lld", path,
						  ex, hb_names[c], hb_names[b], (long long)ni);
		a->node[b] = (int)ni;
	}
	char missing[RT_ERR_LEN / 2];
	size_t len = 0;
	int nmiss = 0;
	missing[0] = 0;
	for (int b = 0; b < RT_HB_COUNT; b++)
		if (rt_hb_required(b) && a->node[b] < 0) {
			int w = snprintf(missing + len, sizeof missing - len, "%s%s", nmiss ? ", " : "",
					 hb_names[b]);
			if (w > 0 && (size_t)w < sizeof missing - len)
				len += (size_t)w;
			nmiss++;
		}
	if (nmiss)
		return rt_err_set(err, RT_ERR_MISMATCH, "%s: %s humanoid lacks the required bone%s %s",
				  path, ex, nmiss > 1 ? "s" : "", missing);
	return 0;
}

/* End Site of a leaf bone when nothing better is known: the bone's own
 * direction, this fraction of the bone it hangs from. */
static double leaf_fraction(int b)
{
	if (b == RT_HB_HEAD)
		return 1.0; /* neck -> head again: about the head's height */
	if (b == RT_HB_LEFT_HAND || b == RT_HB_RIGHT_HAND)
		return 0.75;
	if (b == RT_HB_LEFT_TOES || b == RT_HB_RIGHT_TOES)
		return 0.6;
	if (b == RT_HB_LEFT_FOOT || b == RT_HB_RIGHT_FOOT)
		return 0.35;
	return 0.8;
}

int rt_avatar_from_gltf(const rt_gltf *g, rt_avatar *a, rt_err *err)
{
	memset(a, 0, sizeof *a);
	snprintf(a->path, sizeof a->path, "%s", g->path);
	int rc = vrm_bones(g, a, err);
	if (rc)
		return rc;
	/* each bone's humanoid parent: its nearest humanoid ancestor node */
	int bone_at_node_parent[RT_HB_COUNT];
	for (int b = 0; b < RT_HB_COUNT; b++) {
		bone_at_node_parent[b] = -1;
		a->joint_of[b] = -1;
		if (a->node[b] < 0)
			continue;
		rt_gltf_node_pos(g, a->node[b], a->rest[b]);
		for (int k = g->nodes[a->node[b]].parent; k >= 0 && bone_at_node_parent[b] < 0;
		     k = g->nodes[k].parent)
			for (int c = 0; c < RT_HB_COUNT; c++)
				if (a->node[c] == k) {
					bone_at_node_parent[b] = c;
					break;
				}
		if (b != RT_HB_HIPS && bone_at_node_parent[b] < 0)
			return rt_err_set(err, RT_ERR_MISMATCH,
					  "%s: humanoid bone %s (node %d) is not under the hips", g->path,
					  hb_names[b], a->node[b]);
		if (b == RT_HB_HIPS && bone_at_node_parent[b] >= 0)
			return rt_err_set(err, RT_ERR_MISMATCH,
					  "%s: the hips hang from humanoid bone %s", g->path,
					  hb_names[bone_at_node_parent[b]]);
	}
	/* the skeleton: bones in VRM order, each after its parent */
	rt_skeleton *s = &a->skel;
	int left = 0;
	for (int b = 0; b < RT_HB_COUNT; b++)
		left += a->node[b] >= 0;
	if (left > RT_MAX_JOINTS)
		return rt_err_set(err, RT_ERR_LIMIT, "%s: too many bones", g->path);
	int chan = 0;
	while (left > 0) {
		int progress = 0;
		for (int b = 0; b < RT_HB_COUNT; b++) {
			if (a->node[b] < 0 || a->joint_of[b] >= 0)
				continue;
			int pb = bone_at_node_parent[b];
			if (pb >= 0 && a->joint_of[pb] < 0)
				continue;
			int j = s->njoints++;
			rt_joint *J = &s->joints[j];
			memset(J, 0, sizeof *J);
			snprintf(J->name, sizeof J->name, "%s", hb_names[b]);
			J->parent = pb >= 0 ? a->joint_of[pb] : -1;
			if (pb >= 0)
				rt_v3sub(J->offset, a->rest[b], a->rest[pb]);
			else
				rt_v3copy(J->offset, a->rest[b]);
			static const unsigned char root_ch[6] = {RT_CH_XPOS, RT_CH_YPOS, RT_CH_ZPOS,
								 RT_CH_ZROT, RT_CH_XROT, RT_CH_YROT};
			J->nchan = pb >= 0 ? 3 : 6;
			memcpy(J->chan, pb >= 0 ? root_ch + 3 : root_ch, (size_t)J->nchan);
			J->chan_base = chan;
			chan += J->nchan;
			a->joint_of[b] = j;
			a->bone_of[j] = b;
			left--;
			progress++;
		}
		if (!progress) /* cannot happen: parents are bones, no cycles */
			return rt_err_set(err, RT_ERR_MISMATCH, "%s: humanoid bones form a loop",
					  g->path);
	}
	s->nchannels = chan;
	/* End Sites on the leaves */
	double lo = 1e300, hi = -1e300;
	for (int j = 0; j < s->njoints; j++) {
		int leaf = 1;
		for (int k = 0; k < s->njoints; k++)
			leaf &= s->joints[k].parent != j;
		rt_joint *J = &s->joints[j];
		double p[3];
		rt_v3sub(p, a->rest[a->bone_of[j]], a->rest[a->bone_of[0]]);
		if (leaf && J->parent >= 0) {
			J->has_end = 1;
			rt_v3scale(J->end_offset, J->offset, leaf_fraction(a->bone_of[j]));
		}
		double y = a->rest[a->bone_of[j]][1];
		lo = fmin(lo, y);
		hi = fmax(hi, y + (J->has_end ? J->end_offset[1] : 0));
	}
	a->height = hi - lo;
	if (!(a->height > 0))
		return rt_err_set(err, RT_ERR_INVALID, "%s: the humanoid has no height", g->path);
	return 0;
}

int rt_avatar_load(const char *path, rt_avatar *a, rt_err *err)
{
	rt_gltf g;
	int rc = rt_gltf_load(path, &g, err);
	if (rc)
		return rc;
	rc = rt_avatar_from_gltf(&g, a, err);
	rt_gltf_free(&g);
	return rc;
}

int rt_is_avatar_path(const char *path)
{
	const char *dot = strrchr(path, '.');
	return dot && (!strcasecmp(dot, ".vrm") || !strcasecmp(dot, ".glb") ||
		       !strcasecmp(dot, ".gltf"));
}

int rt_target_load_skeleton(const char *path, rt_skeleton *s, rt_err *err)
{
	if (!rt_is_avatar_path(path))
		return rt_bvh_load_skeleton(path, s, err);
	rt_avatar *a = malloc(sizeof *a);
	if (!a)
		return rt_err_set(err, RT_ERR_NOMEM, "%s: out of memory", path);
	int rc = rt_avatar_load(path, a, err);
	if (!rc)
		*s = a->skel;
	free(a);
	return rc;
}

/* ---------------------------------------------------------- avatar rig */

/* Nearest ancestor of source joint j mapped to a bone the avatar has. */
static int mapped_ancestor(const rt_skeleton *s, const int *bone_of, int j)
{
	for (int k = s->joints[j].parent; k >= 0; k = s->joints[k].parent)
		if (bone_of[k] >= 0)
			return k;
	return -1;
}

int rt_avatar_rig_build(const rt_avatar *a, const rt_skeleton *src, const rt_humanoid_map *hm,
			rt_avatar_rig *ar, rt_err *err)
{
	memset(ar, 0, sizeof *ar);
	const rt_skeleton *as = &a->skel;
	const int ns = src->njoints;
	for (int j = 0; j < ns; j++) {
		ar->bone_of[j] = -1;
		ar->map[j] = j;
	}
	for (int b = 0; b < RT_HB_COUNT; b++) {
		int j = hm->joint[b];
		if (j >= ns)
			return rt_err_set(err, RT_ERR_INVALID, "humanoid map past the source's joints");
		if (j >= 0 && a->joint_of[b] >= 0)
			ar->bone_of[j] = b;
	}
	const int hips = hm->joint[RT_HB_HIPS];
	if (hips < 0 || ar->bone_of[hips] != RT_HB_HIPS)
		return rt_err_set(err, RT_ERR_MISMATCH, "%s: the source has no hips", a->path);

	/* source rest positions */
	double S[RT_MAX_JOINTS][3];
	for (int j = 0; j < ns; j++) {
		const rt_joint *J = &src->joints[j];
		if (J->parent < 0)
			rt_v3copy(S[j], J->offset);
		else
			rt_v3add(S[j], S[J->parent], J->offset);
	}
	double eps_s = 0, eps_a = 1e-6;
	for (int j = 0; j < ns; j++)
		eps_s = fmax(eps_s, rt_v3norm(src->joints[j].offset));
	eps_s *= 1e-6;

	/* A mapped joint that sits on its mapped ancestor in the source (CMU's
	 * zero-length LeftShoulder on Spine1) while the avatar's bone does
	 * not has no direction to give: the normalised distances through a
	 * zero-length source bone say nothing about where the avatar's bone
	 * points (they put it as if in line with its neighbours, measured
	 * 0.26 m off on the VRM 1.0 sample's shoulders). It is carried by the
	 * chain instead: the avatar bone follows its parent. */
	for (int j = 0; j < ns; j++) {
		int b = ar->bone_of[j];
		if (b < 0 || j == hips)
			continue;
		int m = mapped_ancestor(src, ar->bone_of, j);
		if (m < 0)
			continue;
		double vs[3], va[3];
		rt_v3sub(vs, S[j], S[m]);
		rt_v3sub(va, a->rest[b], a->rest[ar->bone_of[m]]);
		if (rt_v3norm(vs) <= eps_s && rt_v3norm(va) > eps_a)
			ar->bone_of[j] = -1;
	}

	/* the two trees must agree on who hangs from whom */
	for (int j = 0; j < ns; j++) {
		int b = ar->bone_of[j];
		if (b < 0 || j == hips)
			continue;
		int m = mapped_ancestor(src, ar->bone_of, j);
		int ai = a->joint_of[b];
		int pa = as->joints[ai].parent;
		/* the avatar's nearest ancestor that the source drives */
		while (pa >= 0) {
			int pb = a->bone_of[pa];
			int driven = hm->joint[pb] >= 0 && ar->bone_of[hm->joint[pb]] == pb;
			if (driven)
				break;
			pa = as->joints[pa].parent;
		}
		int want = pa >= 0 ? a->bone_of[pa] : -1;
		if (m < 0 || ar->bone_of[m] != want)
			return rt_err_set(err, RT_ERR_MISMATCH,
					  "%s: source joint '%s' (%s) hangs from '%s' (%s), but on the avatar %s hangs from %s",
					  a->path, src->joints[j].name, hb_names[b],
					  m >= 0 ? src->joints[m].name : "(root)",
					  m >= 0 ? hb_names[ar->bone_of[m]] : "-", hb_names[b],
					  want >= 0 ? hb_names[want] : "(nothing)");
	}

	/* avatar joints: tgt joint, segments to the next driven bones */
	for (int i = 0; i < as->njoints; i++) {
		int b = a->bone_of[i];
		int j = hm->joint[b];
		ar->tjoint[i] = j >= 0 && ar->bone_of[j] == b ? j : -1;
	}
	for (int i = 0; i < as->njoints; i++) {
		if (ar->tjoint[i] < 0)
			continue;
		int p = as->joints[i].parent;
		while (p >= 0 && ar->tjoint[p] < 0)
			p = as->joints[p].parent;
		if (p < 0)
			continue;
		if (ar->nseg[p] < RT_AV_SEG_MAX) {
			int k = ar->nseg[p]++;
			ar->seg_t[p][k] = ar->tjoint[i];
			rt_v3sub(ar->seg_v[p][k], a->rest[a->bone_of[i]], a->rest[a->bone_of[p]]);
		}
	}

	/* rest alignment C: avatar rest directions onto the source's */
	for (int i = 0; i < as->njoints; i++) {
		int p = as->joints[i].parent;
		double Cp[4];
		if (p >= 0)
			rt_qcopy(Cp, ar->C[p]);
		else
			rt_qident(Cp);
		rt_qcopy(ar->C[i], Cp);
		int j = ar->tjoint[i];
		if (j < 0)
			continue;
		double va[RT_AV_SEG_MAX][3], vs[RT_AV_SEG_MAX][3], w[RT_AV_SEG_MAX];
		int n = 0;
		for (int k = 0; k < ar->nseg[i]; k++) {
			double d[3];
			rt_v3sub(d, S[ar->seg_t[i][k]], S[j]);
			if (rt_v3norm(d) <= eps_s || rt_v3norm(ar->seg_v[i][k]) <= eps_a)
				continue;
			rt_qrot(va[n], Cp, ar->seg_v[i][k]);
			w[n] = rt_v3normalize(va[n]);
			rt_v3copy(vs[n], d);
			rt_v3normalize(vs[n]);
			n++;
		}
		double R[4];
		if (n == 1)
			rt_qfrom_to(R, va[0], vs[0]);
		else if (n >= 2)
			rt_best_rotation(n, (const double(*)[3])va, (const double(*)[3])vs, w, R);
		else
			rt_qident(R);
		rt_qmul(ar->C[i], R, Cp);
		rt_qnormalize(ar->C[i]);
	}

	/* chain scales: each mapped joint's chain from its mapped ancestor */
	double k[RT_MAX_JOINTS] = {0}, keff[RT_MAX_JOINTS];
	int assigned[RT_MAX_JOINTS] = {0};
	double sum_a = 0, sum_s = 0;
	for (int d = 0; d < ns; d++) {
		if (ar->bone_of[d] < 0 || d == hips)
			continue;
		int m = mapped_ancestor(src, ar->bone_of, d);
		int bd = ar->bone_of[d], bm = ar->bone_of[m];
		double va[3], vs[3];
		rt_v3sub(va, a->rest[bd], a->rest[bm]);
		rt_v3sub(vs, S[d], S[m]);
		const double LA = rt_v3norm(va), LS = rt_v3norm(vs);
		double kk = 0; /* both zero-length: 0 (see above for the rest) */
		if (LS > eps_s) {
			kk = LA / LS;
			sum_a += LA;
			sum_s += LS;
		}
		for (int u = d; u != m && u >= 0; u = src->joints[u].parent) {
			if (assigned[u])
				continue;
			assigned[u] = 1;
			k[u] = kk;
		}
	}
	ar->scale = sum_s > 0 ? sum_a / sum_s : 1;
	{
		static const int leg[] = {RT_HB_LEFT_LOWER_LEG, RT_HB_LEFT_FOOT,
					  RT_HB_RIGHT_LOWER_LEG, RT_HB_RIGHT_FOOT};
		double la = 0, ls = 0;
		for (int i = 0; i < 4; i++) {
			int d = hm->joint[leg[i]];
			if (d < 0 || ar->bone_of[d] < 0)
				continue;
			int m = mapped_ancestor(src, ar->bone_of, d);
			la += rt_v3dist(a->rest[leg[i]], a->rest[ar->bone_of[m]]);
			ls += rt_v3dist(S[d], S[m]);
		}
		ar->leg_ratio = ls > eps_s ? la / ls : ar->scale;
	}
	for (int u = 0; u < ns; u++) {
		int p = src->joints[u].parent;
		if (assigned[u] && k[u] > 0)
			keff[u] = k[u];
		else
			keff[u] = p >= 0 ? keff[p] : ar->scale;
		if (!assigned[u])
			k[u] = p >= 0 ? keff[p] : ar->scale;
	}

	/* the rig's target */
	ar->tgt = *src;
	for (int u = 0; u < ns; u++) {
		rt_joint *T = &ar->tgt.joints[u];
		const rt_joint *J = &src->joints[u];
		rt_v3scale(T->offset, J->offset, k[u]);
		if (J->has_end)
			rt_v3scale(T->end_offset, J->end_offset, keff[u]);
	}
	return 0;
}

void rt_avatar_pose(const rt_avatar_rig *ar, const rt_avatar *a, const double *tgt_frame,
		    double *av_frame)
{
	double pos[RT_MAX_JOINTS][3], rot[RT_MAX_JOINTS][4], D[RT_MAX_JOINTS][4];
	rt_skel_fk(&ar->tgt, tgt_frame, pos, rot, NULL);
	const rt_skeleton *as = &a->skel;
	for (int i = 0; i < as->njoints; i++) {
		const rt_joint *J = &as->joints[i];
		const int p = J->parent;
		const int j = ar->tjoint[i];
		if (j < 0) {
			if (p >= 0)
				rt_qcopy(D[i], D[p]);
			else
				rt_qident(D[i]);
		} else {
			double base[4];
			rt_qmul(base, rot[j], ar->C[i]);
			rt_qnormalize(base);
			double r[RT_AV_SEG_MAX][3], m[RT_AV_SEG_MAX][3], w[RT_AV_SEG_MAX];
			int n = 0;
			for (int s = 0; s < ar->nseg[i]; s++) {
				rt_qrot(r[n], base, ar->seg_v[i][s]);
				rt_v3sub(m[n], pos[ar->seg_t[i][s]], pos[j]);
				double lr = rt_v3norm(r[n]), lm = rt_v3norm(m[n]);
				if (lr <= 1e-9 || lm <= 1e-9 * lr)
					continue;
				w[n] = lr;
				rt_v3scale(r[n], r[n], 1 / lr);
				rt_v3scale(m[n], m[n], 1 / lm);
				n++;
			}
			double R[4];
			if (n == 1)
				rt_qfrom_to(R, r[0], m[0]);
			else if (n >= 2)
				rt_best_rotation(n, (const double(*)[3])r, (const double(*)[3])m, w, R);
			else
				rt_qident(R);
			rt_qmul(D[i], R, base);
			rt_qnormalize(D[i]);
		}
		double loc[4];
		if (p >= 0) {
			double pi[4];
			rt_qconj(pi, D[p]);
			rt_qmul(loc, pi, D[i]);
			rt_qnormalize(loc);
		} else {
			rt_qcopy(loc, D[i]);
			for (int c = 0; c < J->nchan; c++)
				if (J->chan[c] <= RT_CH_ZPOS)
					av_frame[J->chan_base + c] = j >= 0 ? pos[j][J->chan[c]]
									    : J->offset[J->chan[c]];
		}
		rt_joint_set_rotation(J, loc, av_frame);
	}
}
