/* Atomic output files for the command-line tools: written to a temporary
 * name beside the target (PATH.tmpXXXXXX) and renamed into place on
 * commit, so a failure or an interruption never leaves half a file. */
#ifndef RT_OUTFILE_H
#define RT_OUTFILE_H

#include <limits.h>
#include <stdio.h>

typedef struct outfile {
	char tmp[PATH_MAX];
	const char *path;
	const char *prog; /* for messages */
	FILE *f;
} outfile;

/* Create the temporary file. Returns 0, or -1 with a message on stderr. */
int outfile_open(outfile *o, const char *prog, const char *path);
/* Flush, fsync, close and rename. Returns 0, or -1 with a message on
 * stderr (the temporary file is removed). */
int outfile_commit(outfile *o);
/* Remove the temporary file (no-op when none is open). */
void outfile_abort(outfile *o);

#endif
