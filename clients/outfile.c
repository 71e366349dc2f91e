#include "outfile.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

int outfile_open(outfile *o, const char *prog, const char *path)
{
	o->path = path;
	o->prog = prog;
	o->f = NULL;
	int n = snprintf(o->tmp, sizeof o->tmp, "%s.tmpXXXXXX", path);
	if (n < 0 || (size_t)n >= sizeof o->tmp) {
		fprintf(stderr, "%s: %s: path too long\n", prog, path);
		return -1;
	}
	int fd = mkstemp(o->tmp);
	if (fd < 0) {
		fprintf(stderr, "%s: %s: cannot create: %s\n", prog, path, strerror(errno));
		return -1;
	}
	o->f = fdopen(fd, "w");
	if (!o->f) {
		int e = errno;
		close(fd);
		unlink(o->tmp);
		fprintf(stderr, "%s: %s: %s\n", prog, path, strerror(e));
		return -1;
	}
	return 0;
}

void outfile_abort(outfile *o)
{
	if (o->f) {
		fclose(o->f);
		o->f = NULL;
		unlink(o->tmp);
	}
}

int outfile_commit(outfile *o)
{
	int bad = fflush(o->f) != 0 || ferror(o->f) || fsync(fileno(o->f)) != 0;
	int e = errno;
	if (fclose(o->f) != 0 && !bad) {
		bad = 1;
		e = errno;
	}
	o->f = NULL;
	if (!bad && rename(o->tmp, o->path) != 0) {
		bad = 1;
		e = errno;
	}
	if (bad) {
		unlink(o->tmp);
		fprintf(stderr, "%s: %s: write failed: %s\n", o->prog, o->path, strerror(e));
		return -1;
	}
	return 0;
}
