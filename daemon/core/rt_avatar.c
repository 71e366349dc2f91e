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

int rt_humanoid_guess_names(int n, const char *const *names, const rt_namemap *m,
			    const char *name, rt_humanoid_map *hm, rt_err *err)
{
	return guess(n, names, m, name, hm, err);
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

static int vrm_bones(const rt_gltf *g, const rt_namemap *node_map, rt_avatar *a, rt_err *err)
{
	const char *path = g->path;
	json_t *ext = json_object_get((json_t *)g->json, "extensions");
	json_t *v1 = ext ? json_object_get(ext, "VRMC_vrm") : NULL;
	json_t *v0 = ext ? json_object_get(ext, "VRM") : NULL;
	for (int b = 0; b < RT_HB_COUNT; b++)
		a->node[b] = -1;
	if ((v1 || v0) && node_map)
		return rt_err_set(err, RT_ERR_INVALID,
				  "%s: a VRM file names its own humanoid bones; a node map is for a plain glTF",
				  path);
	if (!v1 && !v0) {
		/* plain glTF: the node names */
		const char **names = malloc(sizeof *names * (size_t)(g->nnodes ? g->nnodes : 1));
		if (!names)
			return rt_err_set(err, RT_ERR_NOMEM, "%s: out of memory", path);
		for (int i = 0; i < g->nnodes; i++)
			names[i] = g->nodes[i].name;
		rt_humanoid_map hm;
		int rc = rt_humanoid_guess_names(g->nnodes, names, node_map, path, &hm, err);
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
	if (b == RT_HB_LEFT_HAND || b == RT_HB_RIGHT_HAND)
		return 0.75;
	if (b == RT_HB_LEFT_TOES || b == RT_HB_RIGHT_TOES)
		return 0.6;
	if (b == RT_HB_LEFT_FOOT || b == RT_HB_RIGHT_FOOT)
		return 0.35;
	return 0.8;
}

const char *rt_surf_name(int k)
{
	static const char *const n[RT_SURF_COUNT] = {"headTop", "face", "leftHandTip",
						     "rightHandTip"};
	return k >= 0 && k < RT_SURF_COUNT ? n[k] : "?";
}

/* The humanoid bone a node belongs to: itself or its nearest humanoid
 * ancestor (-1: none). */
static int owner_bone(const rt_gltf *g, const rt_avatar *a, int node)
{
	for (int k = node; k >= 0; k = g->nodes[k].parent)
		for (int b = 0; b < RT_HB_COUNT; b++)
			if (a->node[b] == k)
				return b;
	return -1;
}

/* Which surface group a bone's vertices feed: 0 head, 1 left hand (and
 * fingers), 2 right hand, -1 none. */
static int surf_group(int b)
{
	if (b == RT_HB_HEAD || b == RT_HB_LEFT_EYE || b == RT_HB_RIGHT_EYE || b == RT_HB_JAW)
		return 0;
	if (b == RT_HB_LEFT_HAND || (b >= RT_HB_FINGERS && b < RT_HB_FINGERS + 15))
		return 1;
	if (b == RT_HB_RIGHT_HAND || b >= RT_HB_FINGERS + 15)
		return 2;
	return -1;
}

typedef struct surf_acc {
	double top[3], front[3], tip[2][3];
	double top_y, front_z, tip_d[2];
	long n[3];
} surf_acc;

static void surf_vertex(const rt_avatar *a, surf_acc *s, int grp, const double p[3])
{
	if (grp == 0) {
		if (!s->n[0] || p[1] > s->top_y) {
			s->top_y = p[1];
			rt_v3copy(s->top, p);
		}
		/* the face: the most forward vertex above the head joint */
		double z = a->forward * p[2];
		if (p[1] >= a->rest[RT_HB_HEAD][1] && (!s->front_z || z > s->front_z)) {
			s->front_z = z;
			rt_v3copy(s->front, p);
		}
	} else {
		int side = grp - 1;
		int hb = side ? RT_HB_RIGHT_HAND : RT_HB_LEFT_HAND;
		double dir[3], d[3];
		rt_v3sub(dir, a->rest[hb], a->rest[hb - 1]);
		rt_v3normalize(dir);
		rt_v3sub(d, p, a->rest[hb]);
		double t = rt_v3dot(d, dir);
		if (!s->n[grp] || t > s->tip_d[side]) {
			s->tip_d[side] = t;
			rt_v3copy(s->tip[side], p);
		}
	}
	s->n[grp]++;
}

/* Read the mesh vertices at rest and fill a->surf where they say. A mesh
 * the reader cannot use (external buffers, a bad accessor) is an error:
 * the avatar is wrong, not just its surfaces. */
static int surfaces(const rt_gltf *g, rt_avatar *a, rt_err *err)
{
	json_t *nodes = json_object_get((json_t *)g->json, "nodes");
	json_t *meshes = json_object_get((json_t *)g->json, "meshes");
	json_t *skins = json_object_get((json_t *)g->json, "skins");
	surf_acc acc;
	memset(&acc, 0, sizeof acc);
	for (int i = 0; i < g->nnodes && g->bin; i++) {
		json_t *nd = json_array_get(nodes, (size_t)i);
		json_t *mi = json_object_get(nd, "mesh");
		if (!json_is_integer(mi))
			continue;
		json_t *mesh = json_array_get(meshes, (size_t)json_integer_value(mi));
		json_t *prims = json_object_get(mesh, "primitives");
		json_t *si = json_object_get(nd, "skin");
		json_t *skin = json_is_integer(si) ? json_array_get(skins, (size_t)json_integer_value(si)) : NULL;
		if (!json_is_array(prims) || (json_is_integer(si) && !json_is_object(skin)))
			return rt_err_set(err, RT_ERR_PARSE, "%s: node %d: bad mesh or skin", g->path, i);
		/* skin: joint nodes, their skinning matrices J * IBM, owners */
		int nj = 0;
		double (*M)[16] = NULL;
		int *own = NULL;
		if (skin) {
			json_t *joints = json_object_get(skin, "joints");
			nj = json_is_array(joints) ? (int)json_array_size(joints) : 0;
			if (nj <= 0 || nj > RT_GLTF_MAX_NODES)
				return rt_err_set(err, RT_ERR_PARSE, "%s: skin of node %d has no joints", g->path, i);
			M = calloc((size_t)nj, sizeof *M);
			own = calloc((size_t)nj, sizeof *own);
			double *ibm = NULL;
			long nibm = 0;
			int nc = 0, rc = 0;
			json_t *ib = json_object_get(skin, "inverseBindMatrices");
			if (M && own && json_is_integer(ib))
				rc = rt_gltf_accessor(g, (int)json_integer_value(ib), &ibm, &nibm, &nc, err);
			if (!M || !own || rc || (ibm && (nc != 16 || nibm < nj))) {
				free(M);
				free(own);
				free(ibm);
				return rc ? rc : rt_err_set(err, RT_ERR_PARSE, "%s: bad skin on node %d", g->path, i);
			}
			for (int k = 0; k < nj; k++) {
				json_t *jn = json_array_get(joints, (size_t)k);
				json_int_t n = json_is_integer(jn) ? json_integer_value(jn) : -1;
				if (n < 0 || n >= g->nnodes) {
					free(M);
					free(own);
					free(ibm);
					return rt_err_set(err, RT_ERR_PARSE, "%s: skin joint %d is past the nodes", g->path, k);
				}
				double I[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
				const double *B = ibm ? ibm + 16 * k : I;
				for (int c = 0; c < 4; c++)
					for (int r = 0; r < 4; r++) {
						double x = 0;
						for (int q = 0; q < 4; q++)
							x += g->nodes[n].global[q * 4 + r] * B[c * 4 + q];
						M[k][c * 4 + r] = x;
					}
				own[k] = owner_bone(g, a, (int)n);
			}
			free(ibm);
		}
		int rigid = owner_bone(g, a, i);
		for (size_t pi = 0; pi < json_array_size(prims); pi++) {
			json_t *at = json_object_get(json_array_get(prims, pi), "attributes");
			json_t *jp = json_object_get(at, "POSITION");
			json_t *jj = json_object_get(at, "JOINTS_0"), *jw = json_object_get(at, "WEIGHTS_0");
			if (!json_is_integer(jp))
				continue;
			double *P = NULL, *J = NULL, *W = NULL;
			long np = 0, n2 = 0, n3 = 0;
			int c1 = 0, c2 = 0, c3 = 0;
			int rc = rt_gltf_accessor(g, (int)json_integer_value(jp), &P, &np, &c1, err);
			int skinned = skin && json_is_integer(jj) && json_is_integer(jw);
			if (!rc && skinned)
				rc = rt_gltf_accessor(g, (int)json_integer_value(jj), &J, &n2, &c2, err);
			if (!rc && skinned)
				rc = rt_gltf_accessor(g, (int)json_integer_value(jw), &W, &n3, &c3, err);
			if (!rc && (c1 != 3 || (skinned && (n2 != np || n3 != np || c2 != 4 || c3 != 4))))
				rc = rt_err_set(err, RT_ERR_PARSE, "%s: node %d: POSITION / JOINTS_0 / WEIGHTS_0 do not agree",
						g->path, i);
			for (long v = 0; !rc && v < np; v++) {
				double p[3], q[3] = {0, 0, 0};
				int grp;
				if (skinned) {
					int best = 0;
					for (int k = 0; k < 4; k++) {
						int jk = (int)J[v * 4 + k];
						if (jk < 0 || jk >= nj) {
							rc = rt_err_set(err, RT_ERR_PARSE,
									"%s: node %d: vertex %ld has joint %d of %d",
									g->path, i, v, jk, nj);
							break;
						}
						double t[3];
						rt_mat4_point(M[jk], P + 3 * v, t);
						rt_v3axpy(q, q, W[v * 4 + k], t);
						if (W[v * 4 + k] > W[v * 4 + best])
							best = k;
					}
					rt_v3copy(p, q);
					grp = surf_group(own[(int)J[v * 4 + best]]);
				} else {
					rt_mat4_point(g->nodes[i].global, P + 3 * v, p);
					grp = surf_group(rigid);
				}
				if (!rc && grp >= 0 && isfinite(p[0] + p[1] + p[2]))
					surf_vertex(a, &acc, grp, p);
			}
			free(P);
			free(J);
			free(W);
			if (rc) {
				free(M);
				free(own);
				return rc;
			}
		}
		free(M);
		free(own);
	}
	/* what the mesh said, else from the bones */
	const double *head = a->rest[RT_HB_HEAD];
	double up[3];
	rt_v3sub(up, head, a->rest[a->node[RT_HB_NECK] >= 0 ? RT_HB_NECK : RT_HB_SPINE]);
	double hl = a->node[RT_HB_NECK] >= 0 ? rt_v3norm(up) : 0.5 * rt_v3norm(up);
	if (acc.n[0] && acc.top_y > head[1]) {
		rt_v3set(a->surf[RT_SURF_HEAD_TOP], head[0], acc.top_y, head[2]);
		a->surf_mesh[RT_SURF_HEAD_TOP] = 1;
	} else {
		rt_v3set(a->surf[RT_SURF_HEAD_TOP], head[0], head[1] + hl, head[2]);
	}
	double top = a->surf[RT_SURF_HEAD_TOP][1] - head[1];
	if (acc.front_z != 0 && a->forward * (acc.front[2] - head[2]) > 0) {
		rt_v3set(a->surf[RT_SURF_FACE], head[0], acc.front[1], acc.front[2]);
		a->surf_mesh[RT_SURF_FACE] = 1;
	} else {
		rt_v3set(a->surf[RT_SURF_FACE], head[0], head[1] + 0.45 * top,
			 head[2] + a->forward * 0.5 * top);
	}
	for (int side = 0; side < 2; side++) {
		int hb = side ? RT_HB_RIGHT_HAND : RT_HB_LEFT_HAND;
		int k = side ? RT_SURF_RIGHT_HAND_TIP : RT_SURF_LEFT_HAND_TIP;
		double dir[3];
		rt_v3sub(dir, a->rest[hb], a->rest[hb - 1]);
		double fl = rt_v3normalize(dir);
		if (acc.n[1 + side] && acc.tip_d[side] > 0) {
			rt_v3axpy(a->surf[k], a->rest[hb], acc.tip_d[side], dir);
			a->surf_mesh[k] = 1;
			continue;
		}
		/* from the fingers (the farthest distal bone and as much again
		 * as its own bone, the End Site the skeleton gives it), else
		 * three quarters of the forearm */
		double best = 0;
		for (int f = 0; f < 15; f++) {
			int fb = RT_HB_FINGERS + 15 * side + f;
			int pb = f % 3 ? fb - 1 : hb;
			if (a->node[fb] < 0 || a->node[pb] < 0)
				continue;
			double e[3], d[3];
			rt_v3sub(d, a->rest[fb], a->rest[pb]);
			rt_v3axpy(e, a->rest[fb], f % 3 == 2 ? 0.8 : 0, d);
			rt_v3sub(e, e, a->rest[hb]);
			best = fmax(best, rt_v3dot(e, dir));
		}
		rt_v3axpy(a->surf[k], a->rest[hb], best > 0 ? best : 0.75 * fl, dir);
	}
	return 0;
}

int rt_avatar_from_gltf(const rt_gltf *g, rt_avatar *a, rt_err *err)
{
	return rt_avatar_from_gltf_map(g, NULL, a, err);
}

int rt_avatar_from_gltf_map(const rt_gltf *g, const rt_namemap *node_map, rt_avatar *a,
			    rt_err *err)
{
	memset(a, 0, sizeof *a);
	snprintf(a->path, sizeof a->path, "%s", g->path);
	int rc = vrm_bones(g, node_map, a, err);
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
	/* facing: VRM 0.x -Z, VRM 1.0 +Z; a plain glTF by where its toes
	 * (or, without toes, its feet past the ankles' line) point */
	if (a->vrm >= 0) {
		a->forward = a->vrm == 1 ? 1 : -1;
	} else {
		int toe = a->node[RT_HB_LEFT_TOES] >= 0 ? RT_HB_LEFT_TOES : RT_HB_LEFT_FOOT;
		double dz = a->rest[toe][2] - a->rest[toe - 1][2];
		a->forward = dz < 0 ? -1 : 1;
	}
	if ((rc = surfaces(g, a, err)))
		return rc;
	/* End Sites on the leaves (the head's: its top) */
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
			if (a->bone_of[j] == RT_HB_HEAD)
				rt_v3sub(J->end_offset, a->surf[RT_SURF_HEAD_TOP], a->rest[RT_HB_HEAD]);
			else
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
	return rt_avatar_load_map(path, NULL, a, err);
}

int rt_avatar_load_map(const char *path, const rt_namemap *node_map, rt_avatar *a, rt_err *err)
{
	rt_gltf g;
	int rc = rt_gltf_load(path, &g, err);
	if (rc)
		return rc;
	rc = rt_avatar_from_gltf_map(&g, node_map, a, err);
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

/* Rotation taking vectors a[] to b[] (n of them, weights w): with a
 * primary (index pr) and a left/right pair (lf, rt), the primary exactly
 * and the pair's left-to-right line as closely as it can; otherwise the
 * shortest arc (one vector) or the best rotation. */
static void fit_rotation(int n, const double (*a)[3], const double (*b)[3], const double *w,
			 int pr, int lf, int rt, double R[4])
{
	if (pr >= 0 && lf >= 0 && rt >= 0) {
		double fa[9], fb[9];
		for (int s = 0; s < 2; s++) {
			const double (*v)[3] = s ? b : a;
			double *F = s ? fb : fa;
			double e1[3], e2[3], e3[3], l[3];
			rt_v3copy(e1, v[pr]);
			rt_v3normalize(e1);
			rt_v3sub(l, v[lf], v[rt]);
			rt_v3axpy(e2, l, -rt_v3dot(l, e1), e1);
			if (rt_v3normalize(e2) <= 0) {
				pr = -1;
				break;
			}
			rt_v3cross(e3, e1, e2);
			for (int r = 0; r < 3; r++) {
				F[r * 3 + 0] = e1[r];
				F[r * 3 + 1] = e2[r];
				F[r * 3 + 2] = e3[r];
			}
		}
		if (pr >= 0) {
			double m[9];
			for (int r = 0; r < 3; r++)
				for (int c = 0; c < 3; c++)
					m[r * 3 + c] = fb[r * 3 + 0] * fa[c * 3 + 0] +
						       fb[r * 3 + 1] * fa[c * 3 + 1] +
						       fb[r * 3 + 2] * fa[c * 3 + 2];
			rt_mat_to_q(R, m);
			rt_qnormalize(R);
			return;
		}
	}
	if (n == 1)
		rt_qfrom_to(R, a[0], b[0]);
	else if (n >= 2)
		rt_best_rotation(n, a, b, w, R);
	else
		rt_qident(R);
}

static int mirror_bone(int b)
{
	if (b >= RT_HB_LEFT_UPPER_LEG && b <= RT_HB_LEFT_TOES)
		return b + 4;
	if (b >= RT_HB_LEFT_SHOULDER && b <= RT_HB_LEFT_HAND)
		return b + 4;
	if (b >= RT_HB_FINGERS && b < RT_HB_FINGERS + 15)
		return b + 15;
	if (b == RT_HB_LEFT_EYE)
		return RT_HB_RIGHT_EYE;
	return -1;
}

/* Aim avatar joint i also at a surface point of the rig's target: joint t
 * (or its End Site), avatar rest vector v. */
static void add_seg(rt_avatar_rig *ar, int i, int t, int end, const double v[3])
{
	if (ar->nseg[i] >= RT_AV_SEG_MAX)
		return;
	int k = ar->nseg[i]++;
	ar->seg_t[i][k] = t;
	ar->seg_end[i][k] = (unsigned char)end;
	rt_v3copy(ar->seg_v[i][k], v);
}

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

	/* centre and left/right segments */
	for (int i = 0; i < as->njoints; i++) {
		ar->seg_prim[i] = ar->seg_left[i] = ar->seg_right[i] = -1;
		int pb = RT_HB_COUNT, lb = RT_HB_COUNT;
		for (int k = 0; k < ar->nseg[i]; k++) {
			int b = ar->bone_of[ar->seg_t[i][k]];
			if (b >= RT_HB_SPINE && b <= RT_HB_HEAD && b < pb) {
				pb = b;
				ar->seg_prim[i] = k;
			}
			int mb = mirror_bone(b);
			if (mb < 0 || b >= lb)
				continue;
			for (int q = 0; q < ar->nseg[i]; q++)
				if (ar->bone_of[ar->seg_t[i][q]] == mb) {
					lb = b;
					ar->seg_left[i] = k;
					ar->seg_right[i] = q;
				}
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
		int n = 0, pr = -1, lf = -1, rt = -1;
		for (int k = 0; k < ar->nseg[i]; k++) {
			double d[3];
			rt_v3sub(d, S[ar->seg_t[i][k]], S[j]);
			if (rt_v3norm(d) <= eps_s || rt_v3norm(ar->seg_v[i][k]) <= eps_a)
				continue;
			rt_qrot(va[n], Cp, ar->seg_v[i][k]);
			w[n] = rt_v3normalize(va[n]);
			rt_v3copy(vs[n], d);
			rt_v3normalize(vs[n]);
			pr = k == ar->seg_prim[i] ? n : pr;
			lf = k == ar->seg_left[i] ? n : lf;
			rt = k == ar->seg_right[i] ? n : rt;
			n++;
		}
		double R[4];
		fit_rotation(n, (const double(*)[3])va, (const double(*)[3])vs, w, pr, lf, rt, R);
		rt_qmul(ar->C[i], R, Cp);
		rt_qnormalize(ar->C[i]);
	}

	/* chain scales: each mapped joint's chain from its mapped ancestor */
	double k[RT_MAX_JOINTS] = {0}, keff[RT_MAX_JOINTS], chainq[RT_MAX_JOINTS][4];
	for (int u = 0; u < ns; u++)
		rt_qident(chainq[u]);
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
		double Q[4] = {1, 0, 0, 0};
		if (LS > eps_s) {
			kk = LA / LS;
			sum_a += LA;
			sum_s += LS;
			/* the chain turned onto the avatar's direction: a no-op
			 * where C aligned it (one child), the avatar's shape
			 * where a joint branches (where its shoulders sit on its
			 * chest, its hip joints on its hips) */
			double ca[3];
			rt_qrot(ca, ar->C[a->joint_of[bm]], va);
			if (LA > eps_a)
				rt_qfrom_to(Q, vs, ca);
		}
		for (int u = d; u != m && u >= 0; u = src->joints[u].parent) {
			if (assigned[u])
				continue;
			assigned[u] = 1;
			k[u] = kk;
			rt_qcopy(chainq[u], Q);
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
		ar->src_leg = ls / 2;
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
		rt_qrot(T->offset, chainq[u], J->offset);
		rt_v3scale(T->offset, T->offset, k[u]);
		if (J->has_end)
			rt_v3scale(T->end_offset, J->end_offset, keff[u]);
	}

	/* surface points */
	ar->src = *src;
	double top_s = 0, top_t = 0;
	static const int surf_bone[RT_SURF_COUNT] = {RT_HB_HEAD, RT_HB_HEAD, RT_HB_LEFT_HAND,
						     RT_HB_RIGHT_HAND};
	for (int sk = 0; sk < RT_SURF_COUNT; sk++) {
		const int b = surf_bone[sk];
		const int j = hm->joint[b];
		if (j < 0 || ar->bone_of[j] != b)
			continue;
		const int i = a->joint_of[b];
		double vt[3], vs[3], d[3];
		rt_v3sub(d, a->surf[sk], a->rest[b]);
		rt_qrot(vt, ar->C[i], d);
		const double lt = rt_v3norm(vt);
		rt_joint *J = &ar->tgt.joints[j];
		const rt_joint *Js = &src->joints[j];
		if (sk == RT_SURF_HEAD_TOP) {
			top_t = lt;
			if (Js->has_end && rt_v3norm(Js->end_offset) > eps_s) {
				/* the source's head End Site is its head top: the
				 * avatar's is that far along it */
				top_s = rt_v3norm(Js->end_offset);
				rt_v3scale(J->end_offset, Js->end_offset, lt / top_s);
				add_seg(ar, i, j, 1, d);
				continue;
			}
			top_s = 0.25 * ar->src_leg;
			rt_v3scale(vs, vt, lt > 0 ? top_s / lt : 0);
		} else if (sk == RT_SURF_FACE) {
			/* where the avatar's face is, relative to its head top */
			rt_v3scale(vs, vt, top_t > 0 ? top_s / top_t : 0);
		} else {
			/* the farthest End Site past the hand (along the
			 * forearm) is the source's hand tip: the hand's
			 * subtree is scaled so that it reaches the avatar's */
			int m = mapped_ancestor(src, ar->bone_of, j);
			double dir[3];
			rt_v3sub(dir, S[j], S[m >= 0 ? m : j]);
			double fl = rt_v3normalize(dir), best = 0, bestlen = 0;
			int in[RT_MAX_JOINTS] = {0};
			for (int u = j; u < ns; u++) {
				in[u] = u == j || (src->joints[u].parent >= 0 && in[src->joints[u].parent]);
				if (!in[u] || !src->joints[u].has_end)
					continue;
				double e[3];
				rt_v3add(e, S[u], src->joints[u].end_offset);
				rt_v3sub(e, e, S[j]);
				if (rt_v3dot(e, dir) > best) {
					best = rt_v3dot(e, dir);
					bestlen = rt_v3norm(e);
					rt_v3copy(vs, e);
				}
			}
			if (best > eps_s) {
				double f = lt / bestlen;
				for (int u = j + 1; u < ns; u++)
					if (in[u])
						rt_v3scale(ar->tgt.joints[u].offset, src->joints[u].offset, f);
				for (int u = j; u < ns; u++)
					if (in[u] && src->joints[u].has_end)
						rt_v3scale(ar->tgt.joints[u].end_offset,
							   src->joints[u].end_offset, f);
				/* and a tip fixed to the hand where that End Site is
				 * at rest: the avatar's hand is rigid, the source's
				 * fingers may bend */
				rt_v3scale(vt, vs, f);
			} else {
				rt_v3scale(vs, vt, lt > 0 ? 0.75 * fl / lt : 0);
			}
		}
		if (ar->src.njoints >= RT_MAX_JOINTS)
			return rt_err_set(err, RT_ERR_LIMIT, "%s: no room for the surface joints", a->path);
		for (int w = 0; w < 2; w++) {
			rt_skeleton *K = w ? &ar->tgt : &ar->src;
			rt_joint *N = &K->joints[K->njoints];
			memset(N, 0, sizeof *N);
			snprintf(N->name, sizeof N->name, "%s", rt_surf_name(sk));
			N->parent = j;
			N->chan_base = K->nchannels;
			rt_v3copy(N->offset, w ? vt : vs);
			K->njoints++;
		}
		ar->map[ar->src.njoints - 1] = ar->src.njoints - 1;
		ar->bone_of[ar->src.njoints - 1] = -1;
		add_seg(ar, i, ar->src.njoints - 1, 0, d);
	}
	return 0;
}

/* The arms: upper arm bone b of avatar joint i, when it, the lower arm
 * and the hand are driven. (Legs keep the rig's directions: reaching for
 * the rig's feet from the avatar's hip joints measured worse feet, 0.14 m
 * against 0.08 m worst on CMU 131_01.) */
static int limb_of(const rt_avatar_rig *ar, const rt_avatar *a, int i, int *mid, int *tip)
{
	int b = a->bone_of[i];
	if (b != RT_HB_LEFT_UPPER_ARM && b != RT_HB_RIGHT_UPPER_ARM)
		return 0;
	int m = a->joint_of[b + 1], t = a->joint_of[b + 2];
	if (m < 0 || t < 0 || ar->tjoint[i] < 0 || ar->tjoint[m] < 0 || ar->tjoint[t] < 0 ||
	    a->skel.joints[m].parent != i || a->skel.joints[t].parent != m)
		return 0;
	*mid = m;
	*tip = t;
	return 1;
}

/* The rig's target joint the override of avatar joint i aims at (its
 * child in the limb). */
static int ovr_t(const rt_avatar_rig *ar, const rt_avatar *a, int i)
{
	for (int k = i + 1; k < a->skel.njoints; k++)
		if (a->skel.joints[k].parent == i && ar->tjoint[k] >= 0)
			return ar->tjoint[k];
	return -1;
}

/* Two-bone IK: an avatar arm whose root sits elsewhere than the rig's
 * (the avatar's shoulders are where its body has them) still puts its hand
 * where the solve put the rig's, the elbow bent in the rig's plane:
 * contacts are positions, and a hand that follows the rig's arm
 * directions from another shoulder misses the face by the shoulders'
 * offset (measured 0.2 m on the VRM 1.0 sample). Where the hand is out of
 * reach the arm points at it straight. */
static void ik_limb(const rt_avatar_rig *ar, const rt_avatar *a, int i, const double (*pos)[3],
		    const double (*PA)[3], double (*ovr)[3], unsigned char *has_ovr)
{
	int mi, ti;
	if (!limb_of(ar, a, i, &mi, &ti))
		return;
	const double *R = PA[i];
	const double *RT = pos[ar->tjoint[i]], *ET = pos[ar->tjoint[mi]], *H = pos[ar->tjoint[ti]];
	double l1 = rt_v3norm(a->skel.joints[mi].offset), l2 = rt_v3norm(a->skel.joints[ti].offset);
	double u[3], nt[3], ut[3], et[3];
	rt_v3sub(u, H, R);
	double d = rt_v3normalize(u);
	/* the rig's bend: its elbow off its shoulder-hand line */
	rt_v3sub(ut, H, RT);
	rt_v3normalize(ut);
	rt_v3sub(et, ET, RT);
	rt_v3axpy(nt, et, -rt_v3dot(et, ut), ut);
	double v[3];
	rt_v3axpy(v, nt, -rt_v3dot(nt, u), u);
	/* a nearly straight arm has no plane to bend in that would not flip
	 * with noise: the aims as they are */
	if (d <= 1e-9 || rt_v3norm(nt) < 0.1 * fmin(l1, l2) || rt_v3normalize(v) <= 0)
		return;
	double dc = fmin(fmax(d, fabs(l1 - l2) + 1e-9), l1 + l2);
	double x = (l1 * l1 - l2 * l2 + dc * dc) / (2 * dc);
	double h = sqrt(fmax(l1 * l1 - x * x, 0));
	double E[3];
	rt_v3axpy(E, R, x, u);
	rt_v3axpy(E, E, h, v);
	rt_v3sub(ovr[i], E, R);
	has_ovr[i] = 1;
	double tgt[3];
	rt_v3axpy(tgt, R, d, u); /* = H */
	rt_v3sub(ovr[mi], tgt, E);
	has_ovr[mi] = 1;
}

void rt_avatar_pose(const rt_avatar_rig *ar, const rt_avatar *a, const double *tgt_frame,
		    double *av_frame)
{
	double pos[RT_MAX_JOINTS][3], end[RT_MAX_JOINTS][3], rot[RT_MAX_JOINTS][4],
		D[RT_MAX_JOINTS][4], PA[RT_MAX_JOINTS][3], ovr[RT_MAX_JOINTS][3];
	unsigned char has_ovr[RT_MAX_JOINTS] = {0};
	rt_skel_fk(&ar->tgt, tgt_frame, pos, rot, end);
	const rt_skeleton *as = &a->skel;
	for (int i = 0; i < as->njoints; i++) {
		const rt_joint *J = &as->joints[i];
		const int p = J->parent;
		const int j = ar->tjoint[i];
		if (p >= 0) {
			double v[3];
			rt_qrot(v, D[p], J->offset);
			rt_v3add(PA[i], PA[p], v);
		} else {
			rt_v3copy(PA[i], j >= 0 ? pos[j] : J->offset);
		}
		ik_limb(ar, a, i, (const double(*)[3])pos, (const double(*)[3])PA, ovr, has_ovr);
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
			int n = 0, pr = -1, lf = -1, rt = -1;
			for (int s = 0; s < ar->nseg[i]; s++) {
				rt_qrot(r[n], base, ar->seg_v[i][s]);
				const int t = ar->seg_t[i][s];
				if (has_ovr[i] && t == ovr_t(ar, a, i))
					rt_v3copy(m[n], ovr[i]);
				else
					rt_v3sub(m[n], ar->seg_end[i][s] ? end[t] : pos[t], pos[j]);
				double lr = rt_v3norm(r[n]), lm = rt_v3norm(m[n]);
				if (lr <= 1e-9 || lm <= 1e-9 * lr)
					continue;
				w[n] = lr;
				rt_v3scale(r[n], r[n], 1 / lr);
				rt_v3scale(m[n], m[n], 1 / lm);
				pr = s == ar->seg_prim[i] ? n : pr;
				lf = s == ar->seg_left[i] ? n : lf;
				rt = s == ar->seg_right[i] ? n : rt;
				n++;
			}
			double R[4];
			fit_rotation(n, (const double(*)[3])r, (const double(*)[3])m, w, pr, lf, rt, R);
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
