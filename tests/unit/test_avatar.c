/* Unit tests for glTF / VRM avatars (daemon/core/rt_gltf.c, rt_avatar.c).
 *
 * Real data: the two VRM avatars in RT_TEST_DATA (VRM 0.x Godette, VRM 1.0
 * specification sample) and the trimmed CMU fixtures; the Bandai files
 * only from RT_SHARED_MOCAP (skipped when absent). Bad input: small GLB
 * and glTF files written by the test, one defect each.
 */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "rt_avatar.h"
#include "rt_bvh.h"
#include "rt_math.h"
#include "rt_pose.h"
#include "rt_retarget.h"

#define GODETTE RT_TEST_DATA "/Godette_vrm_v4.vrm"
#define VRM1 RT_TEST_DATA "/VRMC_materials_mtoon_UV_Animation_Test.vrm"
#define FIX_MB RT_TEST_DATA "/cmu-mb_13_29-short.bvh"
#define FIX_MAX RT_TEST_DATA "/cmu-3dsmax_131_01-short.bvh"
#define FIX_DAZ RT_TEST_DATA "/cmu-daz-scaled_60_01-short.bvh"

static rt_avatar *load_avatar(const char *path)
{
	rt_avatar *a = calloc(1, sizeof *a);
	rt_err err = {""};
	assert_non_null(a);
	int rc = rt_avatar_load(path, a, &err);
	if (rc)
		print_error("%s\n", err.msg);
	assert_int_equal(rc, 0);
	return a;
}

static rt_bvh *load_bvh(const char *path)
{
	rt_bvh *b = calloc(1, sizeof *b);
	rt_err err = {""};
	assert_non_null(b);
	int rc = rt_bvh_load(path, b, &err);
	if (rc)
		print_error("%s\n", err.msg);
	assert_int_equal(rc, 0);
	return b;
}

/* ------------------------------------------------------- real avatars */

static void test_godette(void **state)
{
	(void)state;
	rt_avatar *a = load_avatar(GODETTE);
	assert_int_equal(a->vrm, 0);
	assert_int_equal(a->skel.njoints, 45);
	assert_int_equal(a->skel.nchannels, 6 + 3 * 44);
	/* no upper chest, eyes or jaw; toes and fingers (no ring finger) */
	assert_int_equal(a->joint_of[RT_HB_UPPER_CHEST], -1);
	assert_int_equal(a->joint_of[RT_HB_LEFT_EYE], -1);
	assert_true(a->joint_of[RT_HB_LEFT_TOES] >= 0);
	assert_int_equal(a->joint_of[rt_hb_find("leftRingProximal")], -1);
	/* the hips: Armature_rootJoint (0.050284) + pelvis (0.595369) */
	assert_true(fabs(a->rest[RT_HB_HIPS][1] - (0.050283998250961304 + 0.5953692495822906)) < 1e-9);
	/* the spine sits on the hips: a zero-length bone */
	assert_true(rt_v3dist(a->rest[RT_HB_SPINE], a->rest[RT_HB_HIPS]) < 1e-6);
	/* VRM 0.x faces -Z: the left side is at -X; left mirrors right */
	for (int b = 0; b < RT_HB_COUNT; b++) {
		const char *n = rt_hb_name(b);
		if (strncmp(n, "left", 4) || a->node[b] < 0)
			continue;
		char r[64];
		snprintf(r, sizeof r, "right%s", n + 4);
		int rb = rt_hb_find(r);
		assert_true(a->node[rb] >= 0);
		assert_true(a->rest[b][0] < 0);
		assert_true(fabs(a->rest[b][0] + a->rest[rb][0]) < 1e-4);
		assert_true(fabs(a->rest[b][1] - a->rest[rb][1]) < 1e-4);
	}
	/* joint names are the bone names, parents first */
	for (int j = 0; j < a->skel.njoints; j++) {
		assert_string_equal(a->skel.joints[j].name, rt_hb_name(a->bone_of[j]));
		assert_true(a->skel.joints[j].parent < j);
	}
	assert_int_equal(a->skel.joints[a->joint_of[RT_HB_LEFT_UPPER_ARM]].parent,
			 a->joint_of[RT_HB_LEFT_SHOULDER]);
	free(a);
}

static void test_vrm1_composed(void **state)
{
	(void)state;
	rt_avatar *a = load_avatar(VRM1);
	assert_int_equal(a->vrm, 1);
	assert_int_equal(a->skel.njoints, 53);
	assert_true(a->joint_of[RT_HB_UPPER_CHEST] < 0);
	assert_true(a->joint_of[RT_HB_LEFT_EYE] >= 0);
	/* Blender-style bone frames composed in full: a T-pose standing on
	 * the floor, legs vertical, arms level, left at +X (facing +Z) */
	for (int s = 0; s < 2; s++) {
		int ul = s ? RT_HB_RIGHT_UPPER_LEG : RT_HB_LEFT_UPPER_LEG;
		int ua = s ? RT_HB_RIGHT_UPPER_ARM : RT_HB_LEFT_UPPER_ARM;
		for (int k = 1; k <= 2; k++) {
			assert_true(fabs(a->rest[ul + k][0] - a->rest[ul][0]) < 1e-6);
			assert_true(fabs(a->rest[ul + k][2] - a->rest[ul][2]) < 1e-6);
			assert_true(fabs(a->rest[ua + k][1] - a->rest[ua][1]) < 1e-6);
			assert_true(fabs(a->rest[ua + k][2] - a->rest[ua][2]) < 1e-6);
		}
		assert_true(fabs(a->rest[ul + 3][1]) < 1e-6); /* toes on the floor */
		assert_true(s ? a->rest[ua][0] < -0.1 : a->rest[ua][0] > 0.1);
	}
	/* summing the translations instead is wrong by decimetres */
	rt_gltf g;
	rt_err err;
	assert_int_equal(rt_gltf_load(VRM1, &g, &err), 0);
	int n = a->node[RT_HB_LEFT_HAND];
	double sum[3] = {0, 0, 0};
	for (int k = n; k >= 0; k = g.nodes[k].parent)
		for (int i = 0; i < 3; i++)
			sum[i] += g.nodes[k].local[12 + i];
	assert_true(rt_v3dist(sum, a->rest[RT_HB_LEFT_HAND]) > 0.3);
	rt_gltf_free(&g);
	free(a);
}

static void test_target_load(void **state)
{
	(void)state;
	rt_skeleton *s = calloc(1, sizeof *s);
	rt_err err;
	assert_int_equal(rt_target_load_skeleton(VRM1, s, &err), 0);
	assert_int_equal(s->njoints, 53);
	assert_string_equal(s->joints[0].name, "hips");
	assert_int_equal(rt_target_load_skeleton(FIX_MB, s, &err), 0);
	assert_int_equal(s->njoints, 31);
	assert_true(rt_is_avatar_path("a/b.VRM") && rt_is_avatar_path("x.glb") &&
		    rt_is_avatar_path("x.gltf") && !rt_is_avatar_path("x.bvh") &&
		    !rt_is_avatar_path("vrm"));
	free(s);
}

/* ---------------------------------------------------------- bad input */

static char tmpdir[64];

static void put32(FILE *f, uint32_t v)
{
	unsigned char c[4] = {(unsigned char)v, (unsigned char)(v >> 8), (unsigned char)(v >> 16),
			      (unsigned char)(v >> 24)};
	fwrite(c, 1, 4, f);
}

/* Write a GLB holding json (and a BIN chunk of binlen zero bytes when
 * binlen > 0); json_len_lie / bin_len_lie are added to the chunk lengths
 * written. */
static const char *write_glb(const char *name, const char *json, int binlen, int json_len_lie,
			     int bin_len_lie)
{
	static char path[128];
	snprintf(path, sizeof path, "%s/%s", tmpdir, name);
	FILE *f = fopen(path, "wb");
	assert_non_null(f);
	size_t jl = strlen(json), jp = (4 - jl % 4) % 4;
	size_t total = 12 + 8 + jl + jp + (binlen > 0 ? 8 + (size_t)binlen : 0);
	put32(f, 0x46546C67u);
	put32(f, 2);
	put32(f, (uint32_t)total);
	put32(f, (uint32_t)(jl + jp + (size_t)json_len_lie));
	put32(f, 0x4E4F534Au);
	fwrite(json, 1, jl, f);
	for (size_t i = 0; i < jp; i++)
		fputc(' ', f);
	if (binlen > 0) {
		put32(f, (uint32_t)(binlen + bin_len_lie));
		put32(f, 0x004E4942u);
		for (int i = 0; i < binlen; i++)
			fputc(0, f);
	}
	fclose(f);
	return path;
}

static void expect_fail(const char *path, int code, const char *what)
{
	rt_avatar *a = calloc(1, sizeof *a);
	rt_err err = {""};
	int rc = rt_avatar_load(path, a, &err);
	if (rc != code || !strstr(err.msg, what) || !strstr(err.msg, path))
		print_error("%s: rc %d, message: %s (wanted %d, '%s')\n", path, rc, err.msg, code,
			    what);
	assert_int_equal(rc, code);
	assert_non_null(strstr(err.msg, what));
	assert_non_null(strstr(err.msg, path)); /* names the file */
	free(a);
}

#define ASSET "\"asset\":{\"version\":\"2.0\"}"
/* a VRM 1.0 humanoid over nodes 0..14, every required bone */
#define BONES15                                                                                  \
	"\"hips\":{\"node\":0},\"spine\":{\"node\":1},\"head\":{\"node\":2},"                    \
	"\"leftUpperLeg\":{\"node\":3},\"leftLowerLeg\":{\"node\":4},\"leftFoot\":{\"node\":5}," \
	"\"rightUpperLeg\":{\"node\":6},\"rightLowerLeg\":{\"node\":7},"                         \
	"\"rightFoot\":{\"node\":8},\"leftUpperArm\":{\"node\":9},"                              \
	"\"leftLowerArm\":{\"node\":10},\"leftHand\":{\"node\":11},"                             \
	"\"rightUpperArm\":{\"node\":12},\"rightLowerArm\":{\"node\":13},"                       \
	"\"rightHand\":{\"node\":14}"
/* nodes 0..14 as a tree: hips -> spine -> head; legs and arms */
#define NODES15(first)                                                                           \
	"\"nodes\":[{" first "\"children\":[1,3,6]},{\"translation\":[0,0.1,0],\"children\":[2,9,12]}," \
	"{\"translation\":[0,0.5,0]},"                                                           \
	"{\"translation\":[0.1,-0.1,0],\"children\":[4]},{\"translation\":[0,-0.4,0],\"children\":[5]}," \
	"{\"translation\":[0,-0.4,0]},"                                                          \
	"{\"translation\":[-0.1,-0.1,0],\"children\":[7]},{\"translation\":[0,-0.4,0],\"children\":[8]}," \
	"{\"translation\":[0,-0.4,0]},"                                                          \
	"{\"translation\":[0.2,0.4,0],\"children\":[10]},{\"translation\":[0.3,0,0],\"children\":[11]}," \
	"{\"translation\":[0.25,0,0]},"                                                          \
	"{\"translation\":[-0.2,0.4,0],\"children\":[13]},{\"translation\":[-0.3,0,0],\"children\":[14]}," \
	"{\"translation\":[-0.25,0,0]}]"
#define VRMC(bones) "\"extensions\":{\"VRMC_vrm\":{\"humanoid\":{\"humanBones\":{" bones "}}}}"

static void test_synthetic_ok(void **state)
{
	(void)state;
	/* the minimal valid avatar loads: the bad ones below differ in one
	 * defect from this */
	const char *p = write_glb("ok.vrm",
				  "{" ASSET "," NODES15("\"translation\":[0,1,0],") "," VRMC(BONES15) "}",
				  16, 0, 0);
	rt_avatar *a = load_avatar(p);
	assert_int_equal(a->skel.njoints, 15);
	assert_true(fabs(a->rest[RT_HB_LEFT_FOOT][1] - (1 - 0.1 - 0.8)) < 1e-12);
	free(a);
	/* and as a .gltf (JSON text) */
	char path[128];
	snprintf(path, sizeof path, "%s/ok.gltf", tmpdir);
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs("{" ASSET "," NODES15("\"matrix\":[1,0,0,0,0,1,0,0,0,0,1,0,0,1,0,1],") "," VRMC(BONES15) "}\n", f);
	fclose(f);
	a = load_avatar(path);
	assert_true(fabs(a->rest[RT_HB_HEAD][1] - 1.6) < 1e-12);
	free(a);
}

static void test_bad_container(void **state)
{
	(void)state;
	/* truncated: a real file cut short, and shorter than a header */
	FILE *in = fopen(GODETTE, "rb");
	assert_non_null(in);
	static unsigned char buf[4096];
	size_t n = fread(buf, 1, sizeof buf, in);
	fclose(in);
	assert_true(n == sizeof buf);
	char path[128];
	snprintf(path, sizeof path, "%s/cut.vrm", tmpdir);
	FILE *f = fopen(path, "wb");
	fwrite(buf, 1, 4096, f);
	fclose(f);
	expect_fail(path, RT_ERR_PARSE, "truncated");
	f = fopen(path, "wb");
	fwrite(buf, 1, 10, f);
	fclose(f);
	expect_fail(path, RT_ERR_PARSE, "truncated");
	/* not glTF at all */
	f = fopen(path, "wb");
	fputs("HIERARCHY\nROOT x\n", f);
	fclose(f);
	expect_fail(path, RT_ERR_PARSE, "not a glTF file");
	/* chunk lengths that lie */
	const char *ok = "{" ASSET "," NODES15("") "," VRMC(BONES15) "}";
	expect_fail(write_glb("lie1.vrm", ok, 16, 64, 0), RT_ERR_PARSE, "JSON chunk says");
	expect_fail(write_glb("lie2.vrm", ok, 16, 0, 8), RT_ERR_PARSE, "says 24 bytes but only 16");
	/* JSON errors, with line and column */
	expect_fail(write_glb("json.vrm", "{" ASSET ",\n\"nodes\":[}", 0, 0, 0), RT_ERR_PARSE,
		    "JSON error at line 2");
	expect_fail(write_glb("nan.vrm", "{" ASSET ",\"nodes\":[{\"translation\":[NaN,0,0]}]}", 0, 0, 0),
		    RT_ERR_PARSE, "JSON error");
	expect_fail(write_glb("dup.vrm", "{" ASSET "," NODES15("") "," VRMC("\"hips\":{\"node\":0},\"hips\":{\"node\":1}") "}", 0, 0, 0),
		    RT_ERR_PARSE, "duplicate");
	expect_fail(write_glb("noasset.vrm", "{\"nodes\":[]}", 0, 0, 0), RT_ERR_PARSE, "asset.version");
}

static void test_bad_nodes(void **state)
{
	(void)state;
	expect_fail(write_glb("cycle.vrm", "{" ASSET ",\"nodes\":[{\"children\":[1]},{\"children\":[0]}]}", 0, 0, 0),
		    RT_ERR_PARSE, "cycle");
	expect_fail(write_glb("self.vrm", "{" ASSET ",\"nodes\":[{\"children\":[0]}]}", 0, 0, 0),
		    RT_ERR_PARSE, "its own child");
	expect_fail(write_glb("two.vrm", "{" ASSET ",\"nodes\":[{\"children\":[2]},{\"children\":[2]},{}]}", 0, 0, 0),
		    RT_ERR_PARSE, "child of both");
	expect_fail(write_glb("past.vrm", "{" ASSET ",\"nodes\":[{\"children\":[7]}]}", 0, 0, 0),
		    RT_ERR_PARSE, "past the 1 nodes");
	expect_fail(write_glb("quat.vrm", "{" ASSET ",\"nodes\":[{\"rotation\":[0,0,0,0]}]}", 0, 0, 0),
		    RT_ERR_PARSE, "not a unit quaternion");
	expect_fail(write_glb("str.vrm", "{" ASSET ",\"nodes\":[{\"scale\":[1,\"x\",1]}]}", 0, 0, 0),
		    RT_ERR_PARSE, "scale[1] is not a finite number");
	expect_fail(write_glb("both.vrm", "{" ASSET ",\"nodes\":[{\"translation\":[0,0,0],\"matrix\":[1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1]}]}", 0, 0, 0),
		    RT_ERR_PARSE, "both a matrix");
	/* finite numbers whose composition is not */
	expect_fail(write_glb("inf.vrm", "{" ASSET ",\"nodes\":[{\"scale\":[1e300,1e300,1e300],\"children\":[1]},{\"translation\":[1e300,0,0]}]}", 0, 0, 0),
		    RT_ERR_PARSE, "not finite");
	/* absurd counts */
	size_t cap = 16 + 3 * (RT_GLTF_MAX_NODES + 2) + 64;
	char *big = malloc(cap);
	assert_non_null(big);
	size_t len = (size_t)sprintf(big, "{" ASSET ",\"nodes\":[{}");
	for (int i = 0; i < RT_GLTF_MAX_NODES; i++)
		len += (size_t)sprintf(big + len, ",{}");
	sprintf(big + len, "]}");
	expect_fail(write_glb("many.vrm", big, 0, 0, 0), RT_ERR_LIMIT, "65537 nodes");
	free(big);
	rt_gltf g;
	rt_err err;
	const char *p = write_glb("acc.glb", "{" ASSET ",\"bufferViews\":[{\"buffer\":0,\"byteLength\":16}],"
					     "\"accessors\":[{\"bufferView\":0,\"componentType\":5126,\"count\":1000000000,\"type\":\"VEC3\"},"
					     "{\"bufferView\":0,\"componentType\":5126,\"count\":2,\"type\":\"VEC3\"},"
					     "{\"bufferView\":0,\"componentType\":5126,\"count\":1,\"type\":\"VEC3\"}]}",
				  16, 0, 0);
	assert_int_equal(rt_gltf_load(p, &g, &err), 0);
	double *v;
	long cnt;
	int nc;
	assert_int_equal(rt_gltf_accessor(&g, 0, &v, &cnt, &nc, &err), RT_ERR_LIMIT);
	assert_int_equal(rt_gltf_accessor(&g, 1, &v, &cnt, &nc, &err), RT_ERR_PARSE);
	assert_non_null(strstr(err.msg, "runs past"));
	assert_int_equal(rt_gltf_accessor(&g, 2, &v, &cnt, &nc, &err), 0);
	assert_int_equal(cnt, 1);
	assert_int_equal(nc, 3);
	free(v);
	assert_int_equal(rt_gltf_accessor(&g, 3, &v, &cnt, &nc, &err), RT_ERR_PARSE);
	rt_gltf_free(&g);
}

static void test_bad_humanoid(void **state)
{
	(void)state;
	expect_fail(write_glb("hb_past.vrm", "{" ASSET "," NODES15("") "," VRMC(BONES15 ",\"neck\":{\"node\":99}") "}", 0, 0, 0),
		    RT_ERR_PARSE, "points at node 99, past the 15 nodes");
	expect_fail(write_glb("hb_missing.vrm", "{" ASSET "," NODES15("") "," VRMC("\"hips\":{\"node\":0},\"spine\":{\"node\":1}") "}", 0, 0, 0),
		    RT_ERR_MISMATCH, "lacks the required bones head, leftUpperLeg");
	expect_fail(write_glb("hb_name.vrm", "{" ASSET "," NODES15("") "," VRMC(BONES15 ",\"tail\":{\"node\":3}") "}", 0, 0, 0),
		    RT_ERR_PARSE, "'tail' is not a humanoid bone");
	expect_fail(write_glb("hb_same.vrm", "{" ASSET "," NODES15("") "," VRMC(BONES15 ",\"neck\":{\"node\":3}") "}", 0, 0, 0),
		    RT_ERR_PARSE, "the same node 3");
	expect_fail(write_glb("hb_0x.vrm", "{" ASSET "," NODES15("") ",\"extensions\":{\"VRM\":{\"humanoid\":{\"humanBones\":{}}}}}", 0, 0, 0),
		    RT_ERR_PARSE, "not an array");
	/* a plain glTF whose node names say nothing */
	expect_fail(write_glb("plain.glb", "{" ASSET "," NODES15("") "}", 0, 0, 0), RT_ERR_MISMATCH,
		    "cannot find the humanoid bones hips");
}

/* ------------------------------------------------------------ mapping */

static void guess_ok(const rt_skeleton *s, const char *family, rt_humanoid_map *hm)
{
	rt_err err = {""};
	int rc = rt_humanoid_guess(s, NULL, "src", hm, &err);
	if (rc)
		print_error("%s\n", err.msg);
	assert_int_equal(rc, 0);
	assert_string_equal(hm->family, family);
}

static const char *bone_src(const rt_skeleton *s, const rt_humanoid_map *hm, const char *bone)
{
	int j = hm->joint[rt_hb_find(bone)];
	return j >= 0 ? s->joints[j].name : "-";
}

static void names_skel(rt_skeleton *s, const char *names)
{
	memset(s, 0, sizeof *s);
	char buf[4096];
	snprintf(buf, sizeof buf, "%s", names);
	char *save = NULL;
	for (char *t = strtok_r(buf, " ", &save); t; t = strtok_r(NULL, " ", &save)) {
		rt_joint *J = &s->joints[s->njoints];
		snprintf(J->name, sizeof J->name, "%s", t);
		J->parent = s->njoints ? 0 : -1;
		s->njoints++;
	}
}

static void test_guess_families(void **state)
{
	(void)state;
	rt_humanoid_map hm;
	rt_bvh *b = load_bvh(FIX_MB);
	guess_ok(&b->skel, "cmu-mb", &hm);
	assert_string_equal(bone_src(&b->skel, &hm, "leftUpperArm"), "LeftArm");
	assert_string_equal(bone_src(&b->skel, &hm, "neck"), "Neck1");
	assert_string_equal(bone_src(&b->skel, &hm, "rightToes"), "RightToeBase");
	rt_bvh_free(b);
	free(b);
	b = load_bvh(FIX_MAX);
	guess_ok(&b->skel, "cmu-3dsmax", &hm);
	assert_string_equal(bone_src(&b->skel, &hm, "leftUpperArm"), "LeftShoulder");
	assert_string_equal(bone_src(&b->skel, &hm, "leftShoulder"), "LeftCollar");
	assert_string_equal(bone_src(&b->skel, &hm, "rightLowerLeg"), "RightKnee");
	rt_bvh_free(b);
	free(b);
	b = load_bvh(FIX_DAZ);
	guess_ok(&b->skel, "cmu-daz", &hm);
	assert_string_equal(bone_src(&b->skel, &hm, "rightUpperArm"), "rShldr");
	assert_string_equal(bone_src(&b->skel, &hm, "leftLowerLeg"), "lShin");
	assert_string_equal(bone_src(&b->skel, &hm, "spine"), "abdomen");
	rt_bvh_free(b);
	free(b);

	rt_skeleton *s = malloc(sizeof *s);
	names_skel(s, "mixamorig:Hips mixamorig:Spine mixamorig:Spine1 mixamorig:Spine2 "
		      "mixamorig:Neck mixamorig:Head mixamorig:LeftUpLeg mixamorig:LeftLeg "
		      "mixamorig:LeftFoot mixamorig:RightUpLeg mixamorig:RightLeg mixamorig:RightFoot "
		      "mixamorig:LeftArm mixamorig:LeftForeArm mixamorig:LeftHand mixamorig:RightArm "
		      "mixamorig:RightForeArm mixamorig:RightHand mixamorig:LeftHandThumb1 "
		      "mixamorig:RightHandPinky3");
	guess_ok(s, "mixamo", &hm);
	assert_string_equal(bone_src(s, &hm, "upperChest"), "mixamorig:Spine2");
	assert_string_equal(bone_src(s, &hm, "leftThumbMetacarpal"), "mixamorig:LeftHandThumb1");
	assert_string_equal(bone_src(s, &hm, "rightLittleDistal"), "mixamorig:RightHandPinky3");
	/* Unity HumanBodyBones: thumbs one joint further out than VRM 1.0 */
	names_skel(s, "Hips Spine Chest Neck Head LeftUpperLeg LeftLowerLeg LeftFoot RightUpperLeg "
		      "RightLowerLeg RightFoot LeftUpperArm LeftLowerArm LeftHand RightUpperArm "
		      "RightLowerArm RightHand LeftThumbProximal LeftThumbIntermediate");
	guess_ok(s, "vrm", &hm);
	assert_string_equal(bone_src(s, &hm, "leftThumbMetacarpal"), "LeftThumbProximal");
	assert_string_equal(bone_src(s, &hm, "leftThumbProximal"), "LeftThumbIntermediate");
	/* VRoid */
	names_skel(s, "J_Bip_C_Hips J_Bip_C_Spine J_Bip_C_Head J_Bip_L_UpperLeg J_Bip_L_LowerLeg "
		      "J_Bip_L_Foot J_Bip_R_UpperLeg J_Bip_R_LowerLeg J_Bip_R_Foot J_Bip_L_UpperArm "
		      "J_Bip_L_LowerArm J_Bip_L_Hand J_Bip_R_UpperArm J_Bip_R_LowerArm J_Bip_R_Hand");
	guess_ok(s, "vroid", &hm);
	assert_string_equal(bone_src(s, &hm, "rightHand"), "J_Bip_R_Hand");

	/* unmappable: the required bones named */
	names_skel(s, "root a b c d e f LeftHand");
	rt_err err = {""};
	assert_int_equal(rt_humanoid_guess(s, NULL, "odd.bvh", &hm, &err), RT_ERR_MISMATCH);
	assert_non_null(strstr(err.msg, "odd.bvh"));
	assert_non_null(strstr(err.msg, "hips, spine, head, leftUpperLeg"));
	assert_null(strstr(err.msg, "leftHand,"));
	/* a map completes it */
	names_skel(s, "root a b c d e f g h i j k l m n o");
	rt_namemap *m = calloc(1, sizeof *m);
	const char *pairs[][2] = {
		{"root", "hips"}, {"a", "spine"}, {"b", "head"}, {"c", "leftUpperLeg"},
		{"d", "leftLowerLeg"}, {"e", "leftFoot"}, {"f", "rightUpperLeg"},
		{"g", "rightLowerLeg"}, {"h", "rightFoot"}, {"i", "leftUpperArm"},
		{"j", "leftLowerArm"}, {"k", "leftHand"}, {"l", "rightUpperArm"},
		{"m", "rightLowerArm"}, {"n", "rightHand"}};
	for (size_t i = 0; i < sizeof pairs / sizeof pairs[0]; i++) {
		strcpy(m->src[m->n], pairs[i][0]);
		strcpy(m->tgt[m->n++], pairs[i][1]);
	}
	assert_int_equal(rt_humanoid_guess(s, m, "odd.bvh", &hm, &err), 0);
	assert_string_equal(hm.family, "map");
	/* and overrides a guess; an unknown bone or joint is an error */
	b = load_bvh(FIX_MB);
	m->n = 0;
	strcpy(m->src[m->n], "Neck");
	strcpy(m->tgt[m->n++], "neck");
	assert_int_equal(rt_humanoid_guess(&b->skel, m, "mb", &hm, &err), 0);
	assert_string_equal(bone_src(&b->skel, &hm, "neck"), "Neck");
	strcpy(m->src[0], "-");
	strcpy(m->tgt[0], "leftToes");
	assert_int_equal(rt_humanoid_guess(&b->skel, m, "mb", &hm, &err), 0);
	assert_string_equal(bone_src(&b->skel, &hm, "leftToes"), "-");
	strcpy(m->src[0], "Neck");
	strcpy(m->tgt[0], "tail");
	assert_int_equal(rt_humanoid_guess(&b->skel, m, "mb", &hm, &err), RT_ERR_MISMATCH);
	assert_non_null(strstr(err.msg, "'tail' is not a VRM humanoid bone"));
	strcpy(m->src[0], "Nope");
	strcpy(m->tgt[0], "neck");
	assert_int_equal(rt_humanoid_guess(&b->skel, m, "mb", &hm, &err), RT_ERR_MISMATCH);
	assert_non_null(strstr(err.msg, "no joint 'Nope'"));
	rt_bvh_free(b);
	free(b);
	free(m);
	free(s);
}

static void test_guess_bandai(void **state)
{
	(void)state;
	char path[512];
	snprintf(path, sizeof path, "%s/dataset-1_bow_normal_001.bvh", RT_SHARED_MOCAP);
	if (access(path, R_OK) != 0)
		skip();
	rt_bvh *b = load_bvh(path);
	rt_humanoid_map hm;
	guess_ok(&b->skel, "bandai", &hm);
	assert_string_equal(bone_src(&b->skel, &hm, "hips"), "Hips"); /* not joint_Root */
	assert_string_equal(bone_src(&b->skel, &hm, "rightUpperArm"), "UpperArm_R");
	rt_bvh_free(b);
	free(b);
}

/* ---------------------------------------------------------- avatar rig */

static void test_rig_chains(void **state)
{
	(void)state;
	const char *avs[] = {GODETTE, VRM1};
	const char *srcs[] = {FIX_MB, FIX_MAX, FIX_DAZ};
	for (int ai = 0; ai < 2; ai++)
		for (int si = 0; si < 3; si++) {
			rt_avatar *a = load_avatar(avs[ai]);
			rt_bvh *b = load_bvh(srcs[si]);
			rt_humanoid_map hm;
			rt_err err;
			guess_ok(&b->skel, si == 0 ? "cmu-mb" : si == 1 ? "cmu-3dsmax" : "cmu-daz", &hm);
			rt_avatar_rig *ar = calloc(1, sizeof *ar);
			int rc = rt_avatar_rig_build(a, &b->skel, &hm, ar, &err);
			if (rc)
				print_error("%s\n", err.msg);
			assert_int_equal(rc, 0);
			const rt_skeleton *t = &ar->tgt;
			/* the source's tree and channels, and the face (no
			 * channels); the head top and hand tips from the CMU
			 * End Sites, moved out to the avatar's */
			assert_true(t->njoints >= b->skel.njoints + 1);
			assert_true(t->njoints <= b->skel.njoints + RT_SURF_COUNT);
			assert_int_equal(ar->src.njoints, t->njoints);
			assert_int_equal(t->nchannels, b->skel.nchannels);
			assert_int_equal(ar->src.nchannels, b->skel.nchannels);
			int fj = rt_skel_find(t, "face");
			assert_true(fj >= b->skel.njoints);
			assert_int_equal(t->joints[fj].nchan, 0);
			double fa[3];
			rt_v3sub(fa, a->surf[RT_SURF_FACE], a->rest[RT_HB_HEAD]);
			assert_true(fabs(rt_v3norm(t->joints[fj].offset) - rt_v3norm(fa)) < 1e-9);
			int hj = hm.joint[RT_HB_HEAD];
			if (b->skel.joints[hj].has_end) {
				double ta[3];
				rt_v3sub(ta, a->surf[RT_SURF_HEAD_TOP], a->rest[RT_HB_HEAD]);
				assert_true(fabs(rt_v3norm(t->joints[hj].end_offset) - rt_v3norm(ta)) < 1e-9);
			}
			double T[RT_MAX_JOINTS][3], TE[RT_MAX_JOINTS][3];
			rt_skel_fk(t, NULL, T, NULL, TE);
			/* every driven bone sits from the next driven one up as
			 * on the avatar */
			int driven = 0;
			for (int i = 0; i < a->skel.njoints; i++) {
				int j = ar->tjoint[i];
				if (j < 0)
					continue;
				driven++;
				for (int s = 0; s < ar->nseg[i]; s++) {
					const int st = ar->seg_t[i][s];
					double d = rt_v3dist(ar->seg_end[i][s] ? TE[st] : T[st], T[j]);
					assert_true(fabs(d - rt_v3norm(ar->seg_v[i][s])) < 1e-9);
				}
			}
			assert_true(driven >= 15);
			/* CMU mb's LeftShoulder sits on Spine1: not driven */
			if (si == 0)
				assert_int_equal(ar->bone_of[rt_skel_find(&b->skel, "LeftShoulder")], -1);
			free(ar);
			rt_bvh_free(b);
			free(b);
			free(a);
		}
}

/* The source's rest changed under the arms (the subtree from joint j0
 * turned by R at rest) with the motion re-expressed so that every global
 * position stays the same. */
static void rerest(rt_bvh *b, int j0, const double R[4])
{
	rt_skeleton *s = &b->skel;
	int sub[RT_MAX_JOINTS] = {0};
	for (int j = 0; j < s->njoints; j++)
		sub[j] = j == j0 || (s->joints[j].parent >= 0 && sub[s->joints[j].parent]);
	double Ri[4];
	rt_qconj(Ri, R);
	for (int f = 0; f < b->nframes; f++) {
		double *fr = b->motion + (size_t)f * (size_t)s->nchannels;
		for (int j = 0; j < s->njoints; j++) {
			if (!sub[j])
				continue;
			double t[3], q[4], o[4];
			rt_joint_local(&s->joints[j], fr, t, q);
			if (j == j0) {
				rt_qmul(o, q, Ri);
			} else {
				double x[4];
				rt_qmul(x, R, q);
				rt_qmul(o, x, Ri);
			}
			rt_joint_set_rotation(&s->joints[j], o, fr);
		}
	}
	for (int j = 0; j < s->njoints; j++) {
		if (!sub[j])
			continue;
		if (j != j0)
			rt_qrot(s->joints[j].offset, R, s->joints[j].offset);
		rt_qrot(s->joints[j].end_offset, R, s->joints[j].end_offset);
	}
}

/* Avatar positions of the whole take retargeted onto a, method m. */
static double *run_avatar_frames(const rt_avatar *a, const rt_bvh *b, rt_method m,
				 double *last_frame);
static double *run_avatar(const rt_avatar *a, const rt_bvh *b, rt_method m)
{
	return run_avatar_frames(a, b, m, NULL);
}

/* ... and the avatar frame of the last source frame into last_frame. */
static double *run_avatar_frames(const rt_avatar *a, const rt_bvh *b, rt_method m,
				 double *last_frame)
{
	rt_humanoid_map hm;
	rt_err err;
	assert_int_equal(rt_humanoid_guess(&b->skel, NULL, "src", &hm, &err), 0);
	rt_avatar_rig *ar = calloc(1, sizeof *ar);
	rt_rig *rig = calloc(1, sizeof *rig);
	assert_int_equal(rt_avatar_rig_build(a, &b->skel, &hm, ar, &err), 0);
	assert_int_equal(rt_rig_build(rig, &ar->src, &ar->tgt, ar->map, &err), 0);
	rig->leg_ratio = ar->leg_ratio;
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	o.method = m;
	o.budget_ms = 0; /* no deadline: the same result on a loaded machine */
	rt_retargeter r;
	assert_int_equal(rt_retargeter_init(&r, rig, &o, &err), 0);
	double *tf = calloc((size_t)ar->tgt.nchannels, sizeof(double));
	double *af = calloc((size_t)a->skel.nchannels, sizeof(double));
	double *out = calloc((size_t)b->nframes * (size_t)a->skel.njoints * 3, sizeof(double));
	for (int f = 0; f < b->nframes; f++) {
		assert_int_equal(rt_retarget_frame(&r, b->motion + (size_t)f * (size_t)b->skel.nchannels,
						   tf, NULL),
				 0);
		rt_avatar_pose(ar, a, tf, af);
		if (last_frame)
			memcpy(last_frame, af, sizeof(double) * (size_t)a->skel.nchannels);
		rt_skel_fk(&a->skel, af, (double(*)[3])(out + (size_t)f * (size_t)a->skel.njoints * 3),
			   NULL, NULL);
	}
	rt_retargeter_free(&r);
	rt_rig_free(rig);
	free(rig);
	free(ar);
	free(tf);
	free(af);
	return out;
}

/* Rest pose: CMU's 3dsMax family has the arms hanging down at rest (its
 * LeftElbow OFFSET is 0 -4.25 0), not a T-pose. The same motion with a
 * T-pose rest (the arms raised 80 degrees at rest, the motion re-expressed
 * so that every position stays the same) must give the avatar (a T-pose)
 * the same motion. */
static void test_rest_not_tpose(void **state)
{
	(void)state;
	rt_avatar *a = load_avatar(GODETTE);
	rt_bvh *t = load_bvh(FIX_MAX), *d = load_bvh(FIX_MAX);
	double R[4], axis[3] = {0, 0, 1};
	int la = rt_skel_find(&d->skel, "LeftShoulder"), ra = rt_skel_find(&d->skel, "RightShoulder");
	rt_qaxis(R, axis, 80 * M_PI / 180);
	rerest(d, la, R);
	rt_qaxis(R, axis, -80 * M_PI / 180);
	rerest(d, ra, R);
	/* the rests differ (the arms raised in d), the motion does not */
	double pt[RT_MAX_JOINTS][3], pd[RT_MAX_JOINTS][3];
	rt_skel_fk(&t->skel, NULL, pt, NULL, NULL);
	rt_skel_fk(&d->skel, NULL, pd, NULL, NULL);
	int lw = rt_skel_find(&d->skel, "LeftWrist");
	assert_true(pd[lw][1] > pt[lw][1] + 5);
	for (int f = 0; f < t->nframes; f += 20) {
		rt_skel_fk(&t->skel, t->motion + (size_t)f * (size_t)t->skel.nchannels, pt, NULL, NULL);
		rt_skel_fk(&d->skel, d->motion + (size_t)f * (size_t)d->skel.nchannels, pd, NULL, NULL);
		for (int j = 0; j < t->skel.njoints; j++)
			assert_true(rt_v3dist(pt[j], pd[j]) < 1e-6);
	}
	for (int m = 0; m < 2; m++) {
		double *ot = run_avatar(a, t, m ? RT_METHOD_ROTATIONS : RT_METHOD_EDM);
		double *od = run_avatar(a, d, m ? RT_METHOD_ROTATIONS : RT_METHOD_EDM);
		double worst = 0;
		for (int f = 0; f < t->nframes; f++)
			for (int i = 0; i < a->skel.njoints; i++) {
				int b = a->bone_of[i];
				if (b >= RT_HB_FINGERS)
					continue; /* fingers follow the hand's twist */
				const double *x = ot + ((size_t)f * (size_t)a->skel.njoints + (size_t)i) * 3;
				const double *y = od + ((size_t)f * (size_t)a->skel.njoints + (size_t)i) * 3;
				worst = fmax(worst, rt_v3dist(x, y));
			}
		print_message("%s: avatar joints, arms-down rest vs T-pose rest: worst %.3g m\n",
			      m ? "rotations" : "edm", worst);
		/* measured: rotations 6e-15 m; edm 2.0e-5 m (the hand-tip
		 * points hang on the hand's twist, which a shortest-arc rest
		 * alignment sets a little differently for the two rests: the
		 * solve starts from a slightly different place, and a cold
		 * solve is held weakly near its start since the bend-side
		 * terms: 4.4e-7 m before them) */
		assert_true(worst < 1e-4);
		free(ot);
		free(od);
	}
	rt_bvh_free(t);
	rt_bvh_free(d);
	free(t);
	free(d);
	free(a);
}

static void test_surfaces(void **state)
{
	(void)state;
	/* Godette: measured on her skinned mesh; a big head */
	rt_avatar *a = load_avatar(GODETTE);
	const double *head = a->rest[RT_HB_HEAD];
	for (int k = 0; k < RT_SURF_COUNT; k++)
		assert_int_equal(a->surf_mesh[k], 1);
	assert_true(a->surf[RT_SURF_HEAD_TOP][1] - head[1] > 0.3);
	assert_true(a->surf[RT_SURF_FACE][2] < head[2] - 0.1); /* in front: -Z */
	assert_true(a->surf[RT_SURF_FACE][1] > head[1]);
	assert_true(a->surf[RT_SURF_LEFT_HAND_TIP][0] < a->rest[RT_HB_LEFT_HAND][0] - 0.1);
	assert_true(fabs(a->surf[RT_SURF_LEFT_HAND_TIP][0] + a->surf[RT_SURF_RIGHT_HAND_TIP][0]) < 1e-3);
	/* the head End Site of the avatar's skeleton is the head top */
	const rt_joint *H = &a->skel.joints[a->joint_of[RT_HB_HEAD]];
	assert_true(H->has_end && fabs(head[1] + H->end_offset[1] - a->surf[RT_SURF_HEAD_TOP][1]) < 1e-12);
	free(a);
	/* the VRM 1.0 sample has no body mesh: from the bones; the hand tip
	 * past the middle finger's distal bone */
	a = load_avatar(VRM1);
	for (int k = 0; k < RT_SURF_COUNT; k++)
		assert_int_equal(a->surf_mesh[k], 0);
	assert_true(a->surf[RT_SURF_FACE][2] > a->rest[RT_HB_HEAD][2]); /* +Z */
	int md = rt_hb_find("leftMiddleDistal");
	assert_true(a->surf[RT_SURF_LEFT_HAND_TIP][0] > a->rest[md][0]);
	assert_true(a->surf[RT_SURF_LEFT_HAND_TIP][0] < a->rest[md][0] + 0.05);
	free(a);
}

/* Where joint name of skeleton s is at frame fr (End Site: end = 1). */
static void joint_at(const rt_skeleton *s, const double *fr, int j, int end, double p[3])
{
	double pos[RT_MAX_JOINTS][3], e[RT_MAX_JOINTS][3];
	rt_skel_fk(s, fr, pos, NULL, e);
	rt_v3copy(p, end ? e[j] : pos[j]);
}

/* A hand that touches the face in the source: the CMU subject's left arm
 * is posed (a search over the shoulder and elbow angles, the fingers
 * straight) so that the tip of the hand touches the face point, held for
 * 30 frames, and retargeted onto Godette (her head is about twice a
 * human's) and the VRM 1.0 sample. */
static void hand_to_face(int which)
{
	rt_avatar *a = load_avatar(which ? VRM1 : GODETTE);
	rt_bvh *b = load_bvh(FIX_MB);
	rt_humanoid_map hm;
	rt_err err;
	assert_int_equal(rt_humanoid_guess(&b->skel, NULL, "mb", &hm, &err), 0);
	rt_avatar_rig *ar = calloc(1, sizeof *ar);
	assert_int_equal(rt_avatar_rig_build(a, &b->skel, &hm, ar, &err), 0);
	const rt_skeleton *S = &ar->src;
	const int nc = S->nchannels;
	const int face = rt_skel_find(S, "face"), tipj = rt_skel_find(S, "LeftHandIndex1");
	const int arm = rt_skel_find(S, "LeftArm"), fore = rt_skel_find(S, "LeftForeArm");
	assert_true(face > 0 && tipj > 0 && S->joints[tipj].has_end);
	double *fr = malloc(sizeof(double) * (size_t)nc);
	memcpy(fr, b->motion + 120 * (size_t)nc, sizeof(double) * (size_t)nc);
	/* the fingers straight, as the avatar's (which the source does not
	 * drive) */
	const char *fingers[] = {"LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb"};
	for (int k = 0; k < 4; k++) {
		const rt_joint *F = &S->joints[rt_skel_find(S, fingers[k])];
		for (int c = 0; c < F->nchan; c++)
			fr[F->chan_base + c] = 0;
	}
	/* coordinate descent on the six arm angles */
	int ch[6] = {S->joints[arm].chan_base, S->joints[arm].chan_base + 1,
		     S->joints[arm].chan_base + 2, S->joints[fore].chan_base,
		     S->joints[fore].chan_base + 1, S->joints[fore].chan_base + 2};
	double pf[3], pt[3];
	joint_at(S, fr, face, 0, pf);
	joint_at(S, fr, tipj, 1, pt);
	double best = rt_v3dist(pf, pt);
	for (double step = 40; step > 0.01; step *= 0.7)
		for (int it = 0; it < 6; it++)
			for (int sgn = -1; sgn <= 1; sgn += 2) {
				fr[ch[it]] += sgn * step;
				joint_at(S, fr, tipj, 1, pt);
				double d = rt_v3dist(pf, pt);
				if (d < best)
					best = d;
				else
					fr[ch[it]] -= sgn * step;
			}
	print_message("source: hand tip %.3g units from the face\n", best);
	assert_true(best < 0.05); /* CMU units: 3 mm */
	rt_bvh *hold = calloc(1, sizeof *hold);
	hold->skel = b->skel;
	hold->nframes = 30;
	hold->frame_time = b->frame_time;
	hold->motion = malloc(sizeof(double) * 30 * (size_t)nc);
	for (int f = 0; f < 30; f++)
		memcpy(hold->motion + (size_t)f * (size_t)nc, fr, sizeof(double) * (size_t)nc);
	double gap[2];
	double *af = malloc(sizeof(double) * (size_t)a->skel.nchannels);
	for (int m = 0; m < 2; m++) {
		free(run_avatar_frames(a, hold, m ? RT_METHOD_ROTATIONS : RT_METHOD_EDM, af));
		/* the last frame: the avatar's face and hand tip, carried by
		 * the head and the hand (rest rotations are identity) */
		double P[RT_MAX_JOINTS][3], G[RT_MAX_JOINTS][4], v[3], f[3], t[3];
		rt_skel_fk(&a->skel, af, P, G, NULL);
		int hj = a->joint_of[RT_HB_HEAD], lj = a->joint_of[RT_HB_LEFT_HAND];
		rt_v3sub(v, a->surf[RT_SURF_FACE], a->rest[RT_HB_HEAD]);
		rt_qrot(f, G[hj], v);
		rt_v3add(f, f, P[hj]);
		rt_v3sub(v, a->surf[RT_SURF_LEFT_HAND_TIP], a->rest[RT_HB_LEFT_HAND]);
		rt_qrot(t, G[lj], v);
		rt_v3add(t, t, P[lj]);
		gap[m] = rt_v3dist(f, t);
	}
	print_message("%s: hand tip to face %.4f m (edm), %.4f m (rotation transfer)\n",
		      which ? "VRM 1.0 sample" : "Godette", gap[0], gap[1]);
	/* measured: VRM 1.0 sample 0.034 m against 0.219 m; Godette (hands
	 * and head far from a human's) 0.137 m against 0.347 m. Not a
	 * contact yet (README: the near-contact pairs the normalised
	 * distances keep, hand to face, disagree with the avatar's hand
	 * length) but a sixth and two fifths of rotation transfer's gap. */
	assert_true(gap[0] < (which ? 0.33 : 0.5) * gap[1]);
	free(af);
	free(hold->motion);
	free(hold);
	free(fr);
	free(ar);
	rt_bvh_free(b);
	free(b);
	free(a);
}

static void test_hand_to_face(void **state)
{
	(void)state;
	hand_to_face(0);
	hand_to_face(1);
}

static int setup(void **state)
{
	(void)state;
	snprintf(tmpdir, sizeof tmpdir, "/tmp/test_avatar.XXXXXX");
	return mkdtemp(tmpdir) ? 0 : -1;
}

static int teardown(void **state)
{
	(void)state;
	char cmd[128];
	snprintf(cmd, sizeof cmd, "rm -rf '%s'", tmpdir);
	return system(cmd) == 0 ? 0 : -1;
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_godette),
		cmocka_unit_test(test_vrm1_composed),
		cmocka_unit_test(test_target_load),
		cmocka_unit_test(test_synthetic_ok),
		cmocka_unit_test(test_bad_container),
		cmocka_unit_test(test_bad_nodes),
		cmocka_unit_test(test_bad_humanoid),
		cmocka_unit_test(test_guess_families),
		cmocka_unit_test(test_guess_bandai),
		cmocka_unit_test(test_rig_chains),
		cmocka_unit_test(test_rest_not_tpose),
		cmocka_unit_test(test_surfaces),
		cmocka_unit_test(test_hand_to_face),
	};
	return cmocka_run_group_tests(tests, setup, teardown);
}
