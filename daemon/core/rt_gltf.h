/* retargetd core: glTF 2.0 reading (the .glb binary container and .gltf
 * JSON), as far as skeletons and skins need it.
 *
 * What is read: the node tree with every node's rest transform composed in
 * full (a matrix, or translation * rotation * scale; never a sum of
 * translations), and on request the accessors of a skin's vertices. The
 * JSON is parsed with jansson and kept (rt_gltf_json) for the extensions
 * that sit on top of glTF (VRM: rt_avatar.h).
 *
 * The reader is strict about what it uses: a GLB whose header or chunk
 * lengths disagree with the file, JSON errors (with line and column), a
 * node that is its own ancestor or the child of two parents, a child
 * index past the nodes, a transform that is not finite numbers, counts
 * beyond the limits below. Errors name the file and what was wrong;
 * nothing is half loaded.
 */
#ifndef RT_GLTF_H
#define RT_GLTF_H

#include <stddef.h>

#include "rt_error.h"
#include "rt_skeleton.h"

/* Sanity limits (not memory budgets): a real avatar has a few hundred
 * nodes and well under a million vertices. */
#define RT_GLTF_MAX_NODES 65536
#define RT_GLTF_MAX_FILE ((size_t)1 << 30)
#define RT_GLTF_MAX_ELEMENTS (1L << 24) /* accessor count */

typedef struct rt_gltf_node {
	char name[RT_NAME_LEN]; /* "node N" when the file has none */
	int parent;		/* -1: a scene root */
	double local[16];	/* rest transform, column-major as glTF */
	double global[16];	/* parent's global * local */
} rt_gltf_node;

typedef struct rt_gltf {
	char path[256]; /* for messages */
	int nnodes;
	rt_gltf_node *nodes; /* nnodes, owned */
	void *json;	     /* the document (json_t *), owned */
	const unsigned char *bin; /* the GLB's BIN chunk, NULL for .gltf */
	size_t bin_len;
	unsigned char *data; /* the file's bytes, owned */
} rt_gltf;

/* Read a .glb / .vrm (binary) or a .gltf (JSON; by content, not name).
 * On success returns 0 (free with rt_gltf_free); on failure a negative
 * rt_status, *g left empty and err holding "PATH: what was wrong". */
int rt_gltf_load(const char *path, rt_gltf *g, rt_err *err);

/* The same from memory (len bytes, copied); name is used in messages. */
int rt_gltf_parse(const char *name, const unsigned char *data, size_t len, rt_gltf *g,
		  rt_err *err);

void rt_gltf_free(rt_gltf *g);

/* The JSON document (jansson's json_t *), owned by g. */
static inline void *rt_gltf_json(const rt_gltf *g) { return g->json; }

/* Read accessor idx as float values: count elements of ncomp components
 * (what the accessor's type says), normalized integer types converted as
 * glTF defines. *out is allocated (count * ncomp doubles); the caller frees
 * it. Only buffers in the GLB BIN chunk are supported. */
int rt_gltf_accessor(const rt_gltf *g, int idx, double **out, long *count, int *ncomp,
		     rt_err *err);

/* Global rest position of node n (the translation of its global
 * transform). */
static inline void rt_gltf_node_pos(const rt_gltf *g, int n, double p[3])
{
	p[0] = g->nodes[n].global[12];
	p[1] = g->nodes[n].global[13];
	p[2] = g->nodes[n].global[14];
}

/* p <- m * (v, 1) for a column-major 4x4 m. */
void rt_mat4_point(const double m[16], const double v[3], double p[3]);

#endif
