#include "recfile.h"

#include <errno.h>
#include <fcntl.h>
#include <libgen.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "outfile.h"
#include "rt_bvh.h"

int recfile_open(recfile *r, const char *prog, const char *path)
{
	memset(r, 0, sizeof *r);
	r->prog = prog;
	r->path = path;
	int n = snprintf(r->part, sizeof r->part, "%s%s", path, RECFILE_SUFFIX);
	if (n < 0 || (size_t)n >= sizeof r->part) {
		fprintf(stderr, "%s: %s: path too long\n", prog, path);
		return -1;
	}
	int fd = open(r->part, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
	if (fd < 0) {
		if (errno == EEXIST)
			fprintf(stderr,
				"%s: %s: exists: a take an earlier run did not finish; recover it "
				"with '%s --recover %s' or remove it\n",
				prog, r->part, prog, r->part);
		else
			fprintf(stderr, "%s: %s: cannot create: %s\n", prog, r->part,
				strerror(errno));
		return -1;
	}
	r->f = fdopen(fd, "w");
	if (!r->f) {
		int e = errno;
		close(fd);
		unlink(r->part);
		fprintf(stderr, "%s: %s: %s\n", prog, r->part, strerror(e));
		return -1;
	}
	return 0;
}

static int failed(recfile *r)
{
	if (!r->err)
		r->err = errno ? errno : EIO;
	return -1;
}

int recfile_flush(recfile *r)
{
	if (!r->f)
		return -1;
	if (fflush(r->f) != 0 || ferror(r->f))
		return failed(r);
	return 0;
}

int recfile_patch(recfile *r, long off, const char *s, size_t n)
{
	if (!r->f || recfile_flush(r))
		return -1;
	if (pwrite(fileno(r->f), s, n, off) != (ssize_t)n)
		return failed(r);
	return 0;
}

int recfile_sync(recfile *r, int64_t now_ns, int force)
{
	if (!r->f)
		return -1;
	if (!force && now_ns - r->last_sync_ns < RECFILE_SYNC_NS)
		return 0;
	r->last_sync_ns = now_ns;
	if (recfile_flush(r) || fdatasync(fileno(r->f)) != 0)
		return failed(r);
	return 0;
}

/* fsync the directory holding path, so a rename survives a power loss. */
static void sync_dir(const char *path)
{
	char d[PATH_MAX];
	snprintf(d, sizeof d, "%s", path);
	int fd = open(dirname(d), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
	if (fd >= 0) {
		fsync(fd);
		close(fd);
	}
}

int recfile_commit(recfile *r)
{
	if (!r->f)
		return -1;
	/* an earlier failed write or sync: keep PATH.partial for --recover */
	int bad = r->err || recfile_flush(r) || fsync(fileno(r->f)) != 0;
	if (bad)
		failed(r);
	if (fclose(r->f) != 0 && !bad)
		bad = failed(r);
	r->f = NULL;
	if (!bad && rename(r->part, r->path) != 0)
		bad = failed(r);
	if (bad || r->err) {
		fprintf(stderr, "%s: %s: write failed: %s (what was written is in %s: '%s --recover %s')\n",
			r->prog, r->path, strerror(r->err), r->part, r->prog, r->part);
		return -1;
	}
	sync_dir(r->path);
	return 0;
}

void recfile_abort(recfile *r)
{
	if (r->f) {
		fclose(r->f);
		r->f = NULL;
		unlink(r->part);
	}
}

/* ------------------------------------------------------------ recovery */

static char *slurp(const char *path, size_t *len, int *e)
{
	FILE *f = fopen(path, "rb");
	char *p = NULL;
	size_t cap = 0, n = 0;
	if (!f) {
		*e = errno;
		return NULL;
	}
	for (;;) {
		if (n == cap) {
			size_t nc = cap ? 2 * cap : 1 << 20;
			char *q = realloc(p, nc + 1);
			if (!q) {
				free(p);
				fclose(f);
				*e = ENOMEM;
				return NULL;
			}
			p = q;
			cap = nc;
		}
		size_t got = fread(p + n, 1, cap - n, f);
		n += got;
		if (got == 0)
			break;
	}
	if (ferror(f)) {
		*e = errno;
		free(p);
		fclose(f);
		return NULL;
	}
	fclose(f);
	p[n] = 0;
	*len = n;
	return p;
}

/* The BVH retarget-sub writes: the header, then frame lines. Keeps the
 * complete lines the reader accepts (it is the judge: a line torn by the
 * crash or damaged by a power loss ends the take) and writes the header
 * with their count. Returns the frames kept, or -1 (not such a BVH) with
 * why set. */
static long recover_bvh(const char *file, const char *text, size_t len, FILE *out, double *ft,
			char *why, size_t whycap)
{
	const char *mot = strstr(text, "\nMOTION\n");
	const char *fr = mot ? strstr(mot, "\nFrames:") : NULL;
	const char *tm = fr ? strstr(fr + 1, "\nFrame Time:") : NULL;
	const char *body = tm ? strchr(tm + 1, '\n') : NULL;
	if (!mot || !fr || fr != mot + 7 || !tm || !body) {
		snprintf(why, whycap, "no MOTION / Frames: / Frame Time: header");
		return -1;
	}
	body++;
	int header_lines = 0;
	for (const char *p = text; p < body; p++)
		header_lines += *p == '\n';
	/* complete lines only: what follows the last line end was torn */
	const char *end = text + len;
	while (end > body && end[-1] != '\n')
		end--;
	long n = 0;
	for (const char *p = body; p < end; p++)
		n += *p == '\n';
	if (n > RT_BVH_MAX_FRAMES)
		n = RT_BVH_MAX_FRAMES;
	char *buf = malloc((size_t)(end - text) + 64);
	if (!buf) {
		snprintf(why, whycap, "out of memory");
		return -1;
	}
	for (int attempt = 0; attempt < 4; attempt++) {
		/* the first n lines of the body */
		const char *stop = body;
		for (long k = 0; k < n; k++)
			stop = strchr(stop, '\n') + 1;
		size_t o = (size_t)(fr + 1 - text);
		memcpy(buf, text, o);
		o += (size_t)sprintf(buf + o, "Frames: %ld", n);
		memcpy(buf + o, tm, (size_t)(body - tm));
		o += (size_t)(body - tm);
		memcpy(buf + o, body, (size_t)(stop - body));
		o += (size_t)(stop - body);
		rt_bvh b;
		rt_err err;
		int rc = rt_bvh_parse("recover", buf, o, 1, &b, &err);
		if (rc == 0) {
			*ft = b.frame_time;
			rt_bvh_free(&b);
			if (fwrite(buf, 1, o, out) != o) {
				free(buf);
				snprintf(why, whycap, "write failed");
				return -1;
			}
			free(buf);
			return n;
		}
		/* "recover:LINE: ..." at a motion line: keep the frames before */
		int line = 0;
		if (sscanf(err.msg, "recover:%d:", &line) == 1 && line > header_lines &&
		    line - header_lines - 1 < n) {
			n = line - header_lines - 1;
			continue;
		}
		snprintf(why, whycap, "%s", err.msg + (strncmp(err.msg, "recover:", 8) ? 0 : 8));
		(void)file;
		break;
	}
	free(buf);
	return -1;
}

/* JSON lines: every complete line that is an object, up to the first that
 * is not (torn or damaged). */
static long recover_jsonl(const char *text, size_t len, FILE *out)
{
	const char *p = text, *end = text + len;
	long n = 0;
	while (p < end) {
		const char *nl = memchr(p, '\n', (size_t)(end - p));
		if (!nl || nl - p < 2 || p[0] != '{' || nl[-1] != '}' || memchr(p, 0, (size_t)(nl - p)))
			break;
		fwrite(p, 1, (size_t)(nl + 1 - p), out);
		n++;
		p = nl + 1;
	}
	return n;
}

int recfile_recover(const char *prog, const char *file, const char *out)
{
	char dst[PATH_MAX];
	size_t fl = strlen(file), sl = strlen(RECFILE_SUFFIX);
	if (out)
		snprintf(dst, sizeof dst, "%s", out);
	else if (fl > sl && !strcmp(file + fl - sl, RECFILE_SUFFIX))
		snprintf(dst, sizeof dst, "%.*s", (int)(fl - sl), file);
	else
		snprintf(dst, sizeof dst, "%s", file);

	if (!out && strcmp(dst, file) && access(dst, F_OK) == 0) {
		fprintf(stderr, "%s: %s: exists; not replaced by what %s holds (remove it first)\n",
			prog, dst, file);
		return 2;
	}
	size_t len;
	int e = 0;
	char *text = slurp(file, &len, &e);
	if (!text) {
		fprintf(stderr, "%s: %s: cannot read: %s\n", prog, file, strerror(e));
		return e == ENOENT ? 2 : 1;
	}
	outfile o;
	if (outfile_open(&o, prog, dst)) {
		free(text);
		return 1;
	}
	char why[RT_ERR_LEN];
	double ft = 0;
	long n;
	int bvh = len >= 9 && !memcmp(text, "HIERARCHY", 9);
	if (bvh)
		n = recover_bvh(file, text, len, o.f, &ft, why, sizeof why);
	else if (len && text[0] == '{')
		n = recover_jsonl(text, len, o.f);
	else {
		n = -1;
		snprintf(why, sizeof why, "neither a BVH nor JSON lines retarget-sub wrote");
	}
	free(text);
	if (n <= 0) {
		outfile_abort(&o);
		if (n == 0)
			fprintf(stderr, "%s: %s: no complete %s to recover\n", prog, file,
				bvh ? "frame" : "line");
		else
			fprintf(stderr, "%s: %s: cannot recover: %s\n", prog, file, why);
		return 2;
	}
	if (outfile_commit(&o))
		return 1;
	if (strcmp(dst, file) && unlink(file) != 0)
		fprintf(stderr, "%s: %s: not removed: %s\n", prog, file, strerror(errno));
	if (bvh)
		fprintf(stderr, "%s: %s: %ld frames (%.2f s) recovered from %s\n", prog, dst, n,
			(double)n * ft, file);
	else
		fprintf(stderr, "%s: %s: %ld lines recovered from %s\n", prog, dst, n, file);
	return 0;
}
