/* retargetd core: glTF 2.0 / GLB reader (see rt_gltf.h).
 *
 * JSON library: jansson (Debian libjansson-dev) rather than cJSON. Both
 * are packaged; jansson reports the line and column of a syntax error
 * (cJSON only a pointer into the text), rejects duplicate object keys on
 * request (JSON_REJECT_DUPLICATES: a VRM humanoid with "leftHand" twice is
 * an error, not a silent last-one-wins), keeps integers apart from reals
 * (a node index of 1.5 is refused instead of truncated), and checks that
 * strings are valid UTF-8. Its reference counting is a few lines more to
 * use correctly; every json_t here belongs to one document freed once.
 */
#include "rt_gltf.h"

#include <errno.h>
#include <jansson.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define GLB_MAGIC 0x46546C67u /* "glTF" */
#define CHUNK_JSON 0x4E4F534Au
#define CHUNK_BIN 0x004E4942u

static uint32_t rd32(const unsigned char *p)
{
	return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

void rt_mat4_point(const double m[16], const double v[3], double p[3])
{
	for (int r = 0; r < 3; r++)
		p[r] = m[r] * v[0] + m[4 + r] * v[1] + m[8 + r] * v[2] + m[12 + r];
}

static void mat4_mul(double o[16], const double a[16], const double b[16])
{
	double t[16];
	for (int c = 0; c < 4; c++)
		for (int r = 0; r < 4; r++) {
			double s = 0;
			for (int k = 0; k < 4; k++)
				s += a[k * 4 + r] * b[c * 4 + k];
			t[c * 4 + r] = s;
		}
	memcpy(o, t, sizeof t);
}

/* Read n finite numbers of array key of obj into v (absent: 0 returned and
 * v untouched; 1 when read). */
static int num_array(const char *path, int node, const json_t *obj, const char *key, int n,
		     double *v, rt_err *err)
{
	json_t *a = json_object_get(obj, key);
	if (!a)
		return 0;
	if (!json_is_array(a) || (int)json_array_size(a) != n)
		return rt_err_set(err, RT_ERR_PARSE, "%s: node %d: \"%s\" is not an array of %d numbers",
				  path, node, key, n);
	for (int i = 0; i < n; i++) {
		json_t *x = json_array_get(a, (size_t)i);
		if (!json_is_number(x) || !isfinite(json_number_value(x)))
			return rt_err_set(err, RT_ERR_PARSE,
					  "%s: node %d: %s[%d] is not a finite number", path, node, key,
					  i);
		v[i] = json_number_value(x);
	}
	return 1;
}

/* Local transform of node i: matrix, or T * R * S. */
static int node_local(const char *path, int i, const json_t *nd, double m[16], rt_err *err)
{
	double mat[16];
	int rc = num_array(path, i, nd, "matrix", 16, mat, err);
	if (rc < 0)
		return rc;
	double t[3] = {0, 0, 0}, q[4] = {0, 0, 0, 1}, s[3] = {1, 1, 1};
	int ht = num_array(path, i, nd, "translation", 3, t, err);
	if (ht < 0)
		return ht;
	int hr = num_array(path, i, nd, "rotation", 4, q, err);
	if (hr < 0)
		return hr;
	int hs = num_array(path, i, nd, "scale", 3, s, err);
	if (hs < 0)
		return hs;
	if (rc) {
		if (ht || hr || hs)
			return rt_err_set(err, RT_ERR_PARSE,
					  "%s: node %d has both a matrix and translation/rotation/scale",
					  path, i);
		memcpy(m, mat, sizeof mat);
		if (m[3] != 0 || m[7] != 0 || m[11] != 0 || m[15] != 1)
			return rt_err_set(err, RT_ERR_PARSE,
					  "%s: node %d: matrix is not an affine transform (last row %g %g %g %g)",
					  path, i, m[3], m[7], m[11], m[15]);
		return 0;
	}
	double qn = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
	if (!(fabs(qn - 1) < 1e-3))
		return rt_err_set(err, RT_ERR_PARSE,
				  "%s: node %d: rotation (%g %g %g %g) is not a unit quaternion", path, i,
				  q[0], q[1], q[2], q[3]);
	double x = q[0] / qn, y = q[1] / qn, z = q[2] / qn, w = q[3] / qn;
	double R[9] = {
		1 - 2 * (y * y + z * z), 2 * (x * y - z * w),	  2 * (x * z + y * w),
		2 * (x * y + z * w),	 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
		2 * (x * z - y * w),	 2 * (y * z + x * w),	  1 - 2 * (x * x + y * y),
	}; /* row-major */
	for (int c = 0; c < 3; c++) {
		for (int r = 0; r < 3; r++)
			m[c * 4 + r] = R[r * 3 + c] * s[c];
		m[c * 4 + 3] = 0;
	}
	m[12] = t[0];
	m[13] = t[1];
	m[14] = t[2];
	m[15] = 1;
	return 0;
}

static int parse_nodes(rt_gltf *g, rt_err *err)
{
	const char *path = g->path;
	json_t *nodes = json_object_get((json_t *)g->json, "nodes");
	if (!nodes) {
		g->nnodes = 0;
		return 0;
	}
	if (!json_is_array(nodes))
		return rt_err_set(err, RT_ERR_PARSE, "%s: \"nodes\" is not an array", path);
	size_t n = json_array_size(nodes);
	if (n > RT_GLTF_MAX_NODES)
		return rt_err_set(err, RT_ERR_LIMIT, "%s: %zu nodes (the limit is %d)", path, n,
				  RT_GLTF_MAX_NODES);
	g->nnodes = (int)n;
	g->nodes = calloc(n ? n : 1, sizeof *g->nodes);
	if (!g->nodes)
		return rt_err_set(err, RT_ERR_NOMEM, "%s: out of memory", path);
	for (int i = 0; i < (int)n; i++)
		g->nodes[i].parent = -1;
	for (int i = 0; i < (int)n; i++) {
		json_t *nd = json_array_get(nodes, (size_t)i);
		rt_gltf_node *N = &g->nodes[i];
		if (!json_is_object(nd))
			return rt_err_set(err, RT_ERR_PARSE, "%s: node %d is not an object", path, i);
		json_t *nm = json_object_get(nd, "name");
		if (nm && !json_is_string(nm))
			return rt_err_set(err, RT_ERR_PARSE, "%s: node %d: \"name\" is not a string",
					  path, i);
		if (nm)
			snprintf(N->name, sizeof N->name, "%s", json_string_value(nm));
		else
			snprintf(N->name, sizeof N->name, "node %d", i);
		int rc = node_local(path, i, nd, N->local, err);
		if (rc)
			return rc;
		json_t *ch = json_object_get(nd, "children");
		if (!ch)
			continue;
		if (!json_is_array(ch))
			return rt_err_set(err, RT_ERR_PARSE, "%s: node %d: \"children\" is not an array",
					  path, i);
		for (size_t k = 0; k < json_array_size(ch); k++) {
			json_t *c = json_array_get(ch, k);
			if (!json_is_integer(c))
				return rt_err_set(err, RT_ERR_PARSE,
						  "%s: node %d: children[%zu] is not an integer", path, i,
						  k);
			json_int_t ci = json_integer_value(c);
			if (ci < 0 || ci >= (json_int_t)n)
				return rt_err_set(err, RT_ERR_PARSE,
						  "%s: node %d: child %lld is past the %zu nodes", path, i,
						  (long long)ci, n);
			if (ci == i)
				return rt_err_set(err, RT_ERR_PARSE,
						  "%s: node %d is its own child (a cycle)", path, i);
			if (g->nodes[ci].parent >= 0)
				return rt_err_set(err, RT_ERR_PARSE,
						  "%s: node %lld is a child of both node %d and node %d",
						  path, (long long)ci, g->nodes[ci].parent, i);
			g->nodes[ci].parent = i;
		}
	}
	/* Every node has at most one parent; a cycle is then a loop of parents
	 * that never reaches a root. */
	for (int i = 0; i < (int)n; i++) {
		int k = i, steps = 0;
		while (k >= 0 && steps <= (int)n) {
			k = g->nodes[k].parent;
			steps++;
		}
		if (k >= 0)
			return rt_err_set(err, RT_ERR_PARSE,
					  "%s: node %d (%s) is its own ancestor (a cycle in the node tree)",
					  path, i, g->nodes[i].name);
	}
	/* Globals, parents first: repeat over the nodes until all are done
	 * (depth passes at most; usually one when parents come first). */
	unsigned char *done = calloc(n ? n : 1, 1);
	if (!done)
		return rt_err_set(err, RT_ERR_NOMEM, "%s: out of memory", path);
	for (int left = (int)n; left > 0;) {
		for (int i = 0; i < (int)n; i++) {
			rt_gltf_node *N = &g->nodes[i];
			if (done[i] || (N->parent >= 0 && !done[N->parent]))
				continue;
			if (N->parent < 0)
				memcpy(N->global, N->local, sizeof N->local);
			else
				mat4_mul(N->global, g->nodes[N->parent].global, N->local);
			done[i] = 1;
			left--;
		}
	}
	free(done);
	for (int i = 0; i < (int)n; i++)
		for (int k = 0; k < 16; k++)
			if (!isfinite(g->nodes[i].global[k]))
				return rt_err_set(err, RT_ERR_PARSE,
						  "%s: node %d (%s): its rest transform is not finite",
						  path, i, g->nodes[i].name);
	return 0;
}

static int parse_json(rt_gltf *g, const char *text, size_t len, rt_err *err)
{
	json_error_t je;
	g->json = json_loadb(text, len, JSON_REJECT_DUPLICATES, &je);
	if (!g->json)
		return rt_err_set(err, RT_ERR_PARSE, "%s: JSON error at line %d column %d: %s",
				  g->path, je.line, je.column, je.text);
	if (!json_is_object((json_t *)g->json))
		return rt_err_set(err, RT_ERR_PARSE, "%s: the JSON is not an object", g->path);
	json_t *asset = json_object_get((json_t *)g->json, "asset");
	json_t *ver = asset ? json_object_get(asset, "version") : NULL;
	if (!json_is_string(ver))
		return rt_err_set(err, RT_ERR_PARSE, "%s: no asset.version (not a glTF file?)",
				  g->path);
	if (strncmp(json_string_value(ver), "2.", 2) != 0)
		return rt_err_set(err, RT_ERR_PARSE, "%s: glTF version %s (only 2.x is read)",
				  g->path, json_string_value(ver));
	return parse_nodes(g, err);
}

int rt_gltf_parse(const char *name, const unsigned char *data, size_t len, rt_gltf *g,
		  rt_err *err)
{
	memset(g, 0, sizeof *g);
	snprintf(g->path, sizeof g->path, "%s", name);
	g->data = malloc(len ? len : 1);
	if (!g->data)
		return rt_err_set(err, RT_ERR_NOMEM, "%s: out of memory", name);
	memcpy(g->data, data, len);
	const unsigned char *d = g->data;
	int rc;
	size_t i = 0;
	while (i < len && (d[i] == ' ' || d[i] == '\t' || d[i] == '\r' || d[i] == '\n'))
		i++;
	if (i < len && d[i] == '{') {
		rc = parse_json(g, (const char *)d, len, err);
	} else if (len < 12) {
		rc = rt_err_set(err, RT_ERR_PARSE, "%s: truncated: %zu bytes, shorter than a GLB header",
				name, len);
	} else if (rd32(d) != GLB_MAGIC) {
		rc = rt_err_set(err, RT_ERR_PARSE, "%s: not a glTF file (no \"glTF\" magic, no JSON)",
				name);
	} else if (rd32(d + 4) != 2) {
		rc = rt_err_set(err, RT_ERR_PARSE, "%s: GLB version %u (only 2 is read)", name,
				rd32(d + 4));
	} else if (rd32(d + 8) != len) {
		rc = rt_err_set(err, RT_ERR_PARSE,
				"%s: the GLB header says %u bytes but the file has %zu (%s)", name,
				rd32(d + 8), len, rd32(d + 8) > len ? "truncated" : "trailing bytes");
	} else if (len < 20) {
		rc = rt_err_set(err, RT_ERR_PARSE, "%s: truncated: no JSON chunk header", name);
	} else {
		uint32_t jl = rd32(d + 12), jt = rd32(d + 16);
		if (jt != CHUNK_JSON) {
			rc = rt_err_set(err, RT_ERR_PARSE,
					"%s: the first GLB chunk is not JSON (type 0x%08x)", name, jt);
		} else if (jl > len - 20) {
			rc = rt_err_set(err, RT_ERR_PARSE,
					"%s: the JSON chunk says %u bytes but only %zu follow", name, jl,
					len - 20);
		} else {
			size_t at = 20 + (size_t)jl;
			rc = 0;
			if (at < len) {
				if (len - at < 8) {
					rc = rt_err_set(err, RT_ERR_PARSE,
							"%s: truncated chunk header at byte %zu", name,
							at);
				} else {
					uint32_t bl = rd32(d + at), bt = rd32(d + at + 4);
					if (bl > len - at - 8)
						rc = rt_err_set(err, RT_ERR_PARSE,
								"%s: the chunk at byte %zu says %u bytes but only %zu follow",
								name, at, bl, len - at - 8);
					else if (bt == CHUNK_BIN) {
						g->bin = d + at + 8;
						g->bin_len = bl;
					}
				}
			}
			if (!rc)
				rc = parse_json(g, (const char *)d + 20, jl, err);
		}
	}
	if (rc)
		rt_gltf_free(g);
	return rc;
}

int rt_gltf_load(const char *path, rt_gltf *g, rt_err *err)
{
	memset(g, 0, sizeof *g);
	FILE *f = fopen(path, "rb");
	if (!f)
		return rt_err_set(err, RT_ERR_IO, "%s: cannot open: %s", path, strerror(errno));
	size_t cap = 1 << 16, n = 0;
	unsigned char *p = malloc(cap);
	int rc = 0;
	while (p) {
		if (n == cap) {
			if (cap >= RT_GLTF_MAX_FILE) {
				rc = rt_err_set(err, RT_ERR_LIMIT, "%s: larger than %zu bytes", path,
						RT_GLTF_MAX_FILE);
				break;
			}
			unsigned char *q = realloc(p, cap * 2);
			if (!q)
				break;
			p = q;
			cap *= 2;
		}
		size_t got = fread(p + n, 1, cap - n, f);
		n += got;
		if (got == 0)
			break;
	}
	if (!rc && !p)
		rc = rt_err_set(err, RT_ERR_NOMEM, "%s: out of memory", path);
	if (!rc && ferror(f))
		rc = rt_err_set(err, RT_ERR_IO, "%s: read error: %s", path, strerror(errno));
	fclose(f);
	if (!rc)
		rc = rt_gltf_parse(path, p, n, g, err);
	free(p);
	return rc;
}

void rt_gltf_free(rt_gltf *g)
{
	if (g->json)
		json_decref((json_t *)g->json);
	free(g->nodes);
	free(g->data);
	memset(g, 0, sizeof *g);
}

/* ------------------------------------------------------------ accessors */

static int get_int(const json_t *o, const char *key, long dflt, long *v)
{
	json_t *x = json_object_get(o, key);
	if (!x) {
		*v = dflt;
		return 0;
	}
	if (!json_is_integer(x) || json_integer_value(x) < 0)
		return -1;
	*v = (long)json_integer_value(x);
	return 0;
}

int rt_gltf_accessor(const rt_gltf *g, int idx, double **out, long *count, int *ncomp,
		     rt_err *err)
{
	const char *path = g->path;
	*out = NULL;
	json_t *accs = json_object_get((json_t *)g->json, "accessors");
	json_t *a = json_is_array(accs) ? json_array_get(accs, (size_t)idx) : NULL;
	if (idx < 0 || !json_is_object(a))
		return rt_err_set(err, RT_ERR_PARSE, "%s: accessor %d does not exist", path, idx);
	long view, off, ctype, cnt;
	if (get_int(a, "bufferView", -1, &view) || get_int(a, "byteOffset", 0, &off) ||
	    get_int(a, "componentType", -1, &ctype) || get_int(a, "count", -1, &cnt) || cnt < 0)
		return rt_err_set(err, RT_ERR_PARSE, "%s: accessor %d: bad bufferView, byteOffset, componentType or count",
				  path, idx);
	if (cnt > RT_GLTF_MAX_ELEMENTS)
		return rt_err_set(err, RT_ERR_LIMIT, "%s: accessor %d: count %ld (the limit is %ld)",
				  path, idx, cnt, RT_GLTF_MAX_ELEMENTS);
	json_t *ty = json_object_get(a, "type");
	static const struct {
		const char *n;
		int c;
	} types[] = {{"SCALAR", 1}, {"VEC2", 2}, {"VEC3", 3}, {"VEC4", 4}, {"MAT4", 16}};
	int nc = 0;
	for (size_t i = 0; json_is_string(ty) && i < sizeof types / sizeof types[0]; i++)
		if (!strcmp(json_string_value(ty), types[i].n))
			nc = types[i].c;
	if (!nc)
		return rt_err_set(err, RT_ERR_PARSE, "%s: accessor %d: unsupported type", path, idx);
	int csize;
	switch (ctype) {
	case 5120:
	case 5121: csize = 1; break;
	case 5122:
	case 5123: csize = 2; break;
	case 5125:
	case 5126: csize = 4; break;
	default:
		return rt_err_set(err, RT_ERR_PARSE, "%s: accessor %d: componentType %ld", path, idx,
				  ctype);
	}
	int norm = json_is_true(json_object_get(a, "normalized"));
	double *v = calloc((size_t)(cnt ? cnt : 1) * (size_t)nc, sizeof(double));
	if (!v)
		return rt_err_set(err, RT_ERR_NOMEM, "%s: out of memory", path);
	if (view < 0) { /* all zeros (sparse accessors are not read) */
		*out = v;
		*count = cnt;
		*ncomp = nc;
		return 0;
	}
	json_t *views = json_object_get((json_t *)g->json, "bufferViews");
	json_t *bv = json_is_array(views) ? json_array_get(views, (size_t)view) : NULL;
	long buf, voff, vlen, stride;
	if (!json_is_object(bv) || get_int(bv, "buffer", -1, &buf) ||
	    get_int(bv, "byteOffset", 0, &voff) || get_int(bv, "byteLength", -1, &vlen) ||
	    get_int(bv, "byteStride", 0, &stride) || vlen < 0) {
		free(v);
		return rt_err_set(err, RT_ERR_PARSE, "%s: accessor %d: bad bufferView %ld", path, idx,
				  view);
	}
	if (buf != 0 || !g->bin) {
		free(v);
		return rt_err_set(err, RT_ERR_PARSE,
				  "%s: accessor %d: data outside the GLB's BIN chunk is not read",
				  path, idx);
	}
	size_t esize = (size_t)csize * (size_t)nc;
	size_t st = stride ? (size_t)stride : esize;
	if ((size_t)voff > g->bin_len || (size_t)vlen > g->bin_len - (size_t)voff ||
	    (cnt > 0 && ((size_t)off + st * (size_t)(cnt - 1) + esize > (size_t)vlen)) ||
	    (stride && (size_t)stride < esize)) {
		free(v);
		return rt_err_set(err, RT_ERR_PARSE,
				  "%s: accessor %d: its data runs past its buffer view or the BIN chunk",
				  path, idx);
	}
	const unsigned char *base = g->bin + voff + off;
	for (long e = 0; e < cnt; e++)
		for (int c = 0; c < nc; c++) {
			const unsigned char *p = base + st * (size_t)e + (size_t)(c * csize);
			double x;
			switch (ctype) {
			case 5120: x = (signed char)p[0]; if (norm) x = fmax(x / 127.0, -1); break;
			case 5121: x = p[0]; if (norm) x /= 255.0; break;
			case 5122: x = (int16_t)(p[0] | p[1] << 8); if (norm) x = fmax(x / 32767.0, -1); break;
			case 5123: x = (uint16_t)(p[0] | p[1] << 8); if (norm) x /= 65535.0; break;
			case 5125: x = rd32(p); break;
			default: {
				uint32_t u = rd32(p);
				float fl;
				memcpy(&fl, &u, sizeof fl);
				x = fl;
			}
			}
			v[e * nc + c] = x;
		}
	*out = v;
	*count = cnt;
	*ncomp = nc;
	return 0;
}
