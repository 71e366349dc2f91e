/* Crash-safe recording files for retarget-sub (issue 19).
 *
 * A take is written as it arrives to PATH.partial: every record (a BVH
 * frame line, a JSON line) reaches the kernel when it is written (one
 * write(2) per record, so a kill -9 of the recorder loses nothing but, at
 * worst, a line being written), and the file is fdatasync'ed once a second
 * (a power loss loses at most the last second). A BVH's "Frames:" count and
 * "Frame Time:" are fixed-width fields patched in place at each sync. On a
 * normal end the file is synced and renamed to PATH. After a crash,
 * `retarget-sub --recover PATH.partial` writes PATH: every complete frame
 * (or JSON line) before the first torn or damaged one, with the count made
 * right (recfile_recover).
 */
#ifndef RT_RECFILE_H
#define RT_RECFILE_H

#include <limits.h>
#include <stdint.h>
#include <stdio.h>

#define RECFILE_SUFFIX ".partial"
#define RECFILE_SYNC_NS 1000000000LL /* fdatasync at most this often */

typedef struct recfile {
	const char *prog, *path;
	char part[PATH_MAX];
	FILE *f;
	int64_t last_sync_ns;
	int err; /* errno of the first failed write or sync, 0 if none */
} recfile;

/* Create PATH.partial (refused if it exists: an earlier take to recover or
 * remove). Returns 0, or -1 with a message on stderr. */
int recfile_open(recfile *r, const char *prog, const char *path);
/* After a record: hand everything buffered to the kernel. 0 or -1 (the
 * error is kept in r->err; reported by recfile_commit). */
int recfile_flush(recfile *r);
/* Overwrite n bytes at offset off (a fixed-width header field). */
int recfile_patch(recfile *r, long off, const char *s, size_t n);
/* fdatasync if RECFILE_SYNC_NS have passed since the last one (or force). */
int recfile_sync(recfile *r, int64_t now_ns, int force);
/* Flush, fdatasync, close and rename PATH.partial to PATH. 0, or -1 with a
 * message (PATH.partial is then left for --recover). */
int recfile_commit(recfile *r);
/* Close and remove PATH.partial (nothing worth keeping). */
void recfile_abort(recfile *r);

/* Recover a recording left by a crash: file (a BVH or JSON lines written by
 * retarget-sub) -> out (NULL: file without its ".partial", or file itself
 * when it has none), written atomically; file is removed when out is
 * another path. Prints what was kept. Returns an exit status: 0, 2 (file
 * is not a recording, or holds no complete frame), 1 (I/O). */
int recfile_recover(const char *prog, const char *file, const char *out);

#endif
