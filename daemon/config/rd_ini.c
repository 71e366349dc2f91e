#include "rd_ini.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>

static int blank(char c)
{
	return c == ' ' || c == '\t' || c == '\r' || c == '\n' || c == '\v' || c == '\f';
}

static char *lskip(char *s)
{
	while (*s && blank(*s))
		s++;
	return s;
}

static void rstrip(char *s)
{
	size_t n = strlen(s);
	while (n && blank(s[n - 1]))
		s[--n] = 0;
}

/* Cut an end-of-line comment: ";" after a blank (as libinih did). */
static void cut_comment(char *s)
{
	for (char *p = s; *p; p++)
		if (*p == ';' && p > s && blank(p[-1])) {
			*p = 0;
			break;
		}
	rstrip(s);
}

typedef struct pending {
	int have;
	int line;
	int ncont;
	char key[RD_INI_MAX_LINE + 1];
	char value[RD_INI_MAX_LINE + 1];
} pending;

typedef struct reader {
	const char *path;
	rd_ini_fn fn;
	void *user;
	char section[RD_INI_MAX_LINE + 1];
	pending p;
	rt_err *err;
} reader;

static int flush(reader *r)
{
	if (!r->p.have)
		return 0;
	r->p.have = 0;
	char msg[RT_ERR_LEN - 64];
	msg[0] = 0;
	if (r->fn(r->user, r->section, r->p.key, r->p.value, r->p.ncont, msg, sizeof msg))
		return rt_err_set(r->err, RT_ERR_PARSE, "%s:%d: %s", r->path, r->p.line,
				  msg[0] ? msg : "refused");
	return 0;
}

static int syntax(reader *r, int line, const char *why)
{
	return rt_err_set(r->err, RT_ERR_PARSE, "%s:%d: %s", r->path, line, why);
}

/* One physical line (NUL-terminated, its newline still on). */
static int take_line(reader *r, char *raw, int line)
{
	const int indented = raw[0] == ' ' || raw[0] == '\t';
	char *s = lskip(raw);
	rstrip(s);
	if (!*s) { /* a blank line ends a continued value */
		int rc = flush(r);
		return rc;
	}
	if (*s == '#' || *s == ';')
		return 0; /* comments do not end a value: they may sit inside a list */
	if (indented && r->p.have) {
		cut_comment(s);
		size_t have = strlen(r->p.value), add = strlen(s);
		if (have + 1 + add > RD_INI_MAX_LINE)
			return syntax(r, line, "value longer than 65536 bytes (joined over lines)");
		if (have)
			r->p.value[have++] = ' ';
		memcpy(r->p.value + have, s, add + 1);
		r->p.ncont++;
		return 0;
	}
	int rc = flush(r);
	if (rc)
		return rc;
	if (*s == '[') {
		char *close = strchr(s + 1, ']');
		if (!close)
			return syntax(r, line, "section line without ']'");
		char *after = lskip(close + 1);
		if (*after && *after != ';' && *after != '#')
			return syntax(r, line, "text after the section's ']'");
		*close = 0; /* the name exactly as written between the brackets */
		memmove(r->section, s + 1, strlen(s + 1) + 1);
		return 0;
	}
	char *sep = s + strcspn(s, "=:");
	if (!*sep || sep == s)
		return syntax(r, line, "syntax error (expected [section] or key = value)");
	*sep = 0;
	char *key = s;
	rstrip(key);
	char *value = lskip(sep + 1);
	cut_comment(value);
	if (!*key)
		return syntax(r, line, "syntax error (expected [section] or key = value)");
	memmove(r->p.key, key, strlen(key) + 1);
	memmove(r->p.value, value, strlen(value) + 1);
	r->p.line = line;
	r->p.ncont = 0;
	r->p.have = 1;
	return 0;
}

int rd_ini_parse(FILE *f, const char *path, rd_ini_fn fn, void *user, rt_err *err)
{
	reader *r = calloc(1, sizeof *r);
	if (!r)
		return rt_err_set(err, RT_ERR_NOMEM, "%s: out of memory", path);
	r->path = path;
	r->fn = fn;
	r->user = user;
	r->err = err;
	char *buf = NULL;
	size_t cap = 0;
	ssize_t n;
	int line = 0, rc = 0;
	errno = 0;
	while (!rc && (n = getline(&buf, &cap, f)) >= 0) {
		line++;
		char *s = buf;
		if (line == 1 && n >= 3 && !memcmp(s, "\xEF\xBB\xBF", 3)) {
			s += 3;
			n -= 3;
		}
		if (memchr(s, 0, (size_t)n))
			rc = syntax(r, line, "NUL byte in the line");
		else if (n > RD_INI_MAX_LINE)
			rc = syntax(r, line, "line longer than 65536 bytes");
		else
			rc = take_line(r, s, line);
	}
	if (!rc && ferror(f))
		rc = rt_err_set(err, RT_ERR_IO, "%s:%d: read error: %s", path, line, strerror(errno));
	if (!rc)
		rc = flush(r);
	free(buf);
	free(r);
	return rc;
}
