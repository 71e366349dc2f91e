/* retargetd core: BVH reader and writer.
 *
 * The reader is a small hand-written lexer over an in-memory buffer (not
 * NUL-terminated) plus a recursive-descent parser for the HIERARCHY and a
 * line-oriented pass over MOTION. Line ends are LF, CRLF or a lone CR, each
 * counting as one line, so messages match what an editor shows for files
 * with mixed endings (CMU's 3dsMax conversions).
 *
 * Layout rules that are about lines rather than tokens: the operands of
 * OFFSET, CHANNELS, "Frames:" and "Frame Time:" must be on the keyword's
 * line, a joint name is the rest of its ROOT/JOINT line (as in Blender's
 * importer, so names with spaces survive), and one motion line is one
 * frame. Everywhere else whitespace and line ends are interchangeable.
 * Keywords and channel names are matched case-insensitively; exporters
 * disagree on "End Site" / "End site" and nothing is lost by accepting
 * both.
 *
 * Numbers are converted with strtod_l in the "C" locale so a daemon that
 * called setlocale() still reads "0.5" and writes "0.5", never "0,5".
 */
#include "rt_bvh.h"

#include <errno.h>
#include <limits.h>
#include <locale.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

/* Sanity cap for rt_bvh_load: the largest file RT_BVH_MAX_FRAMES frames of
 * a 132-channel skeleton would plausibly need, rounded up. Stops a path
 * such as /dev/zero from eating memory. */
#define RT_BVH_MAX_FILE ((size_t)4 << 30)

/* ---- lexer ----------------------------------------------------------- */

typedef struct lexer {
	const char *name; /* for messages */
	const char *start, *p, *end;
	int line;	  /* 1-based line of *p */
	locale_t cloc;
	rt_err *err;
} lexer;

typedef struct tok {
	const char *s;
	size_t n;
	int line;
} tok;

static int is_hspace(char c)
{
	return c == ' ' || c == '\t' || c == '\v' || c == '\f';
}

static int is_eol(char c) { return c == '\n' || c == '\r'; }

/* Consume one line end at p (LF, CRLF or CR). */
static void lx_newline(lexer *lx)
{
	if (*lx->p == '\r' && lx->p + 1 < lx->end && lx->p[1] == '\n')
		lx->p++;
	lx->p++;
	if (lx->line < INT_MAX) /* only a >2 GiB buffer of line ends */
		lx->line++;
}

static void lx_skip_hspace(lexer *lx)
{
	while (lx->p < lx->end && is_hspace(*lx->p))
		lx->p++;
}

/* 1 if only horizontal space remains before the end of this line. */
static int lx_at_eol(lexer *lx)
{
	lx_skip_hspace(lx);
	return lx->p >= lx->end || is_eol(*lx->p);
}

static void lx_read(lexer *lx, tok *t)
{
	t->s = lx->p;
	t->line = lx->line;
	while (lx->p < lx->end && !is_hspace(*lx->p) && !is_eol(*lx->p))
		lx->p++;
	t->n = (size_t)(lx->p - t->s);
}

/* Next token anywhere; 0 at end of input. */
static int lx_next(lexer *lx, tok *t)
{
	for (;;) {
		lx_skip_hspace(lx);
		if (lx->p >= lx->end)
			return 0;
		if (!is_eol(*lx->p))
			break;
		lx_newline(lx);
	}
	lx_read(lx, t);
	return 1;
}

/* Next token on the current line only; 0 at the line end. */
static int lx_next_inline(lexer *lx, tok *t)
{
	if (lx_at_eol(lx))
		return 0;
	lx_read(lx, t);
	return 1;
}

/* Line number to report at end of input: the last line that exists (a
 * final line end does not start a new, empty line). */
static int lx_eof_line(const lexer *lx)
{
	if (lx->line > 1 && lx->end > lx->start && is_eol(lx->end[-1]))
		return lx->line - 1;
	return lx->line;
}

static int tok_is(const tok *t, const char *kw)
{
	size_t n = strlen(kw);

	return t->n == n && strncasecmp(t->s, kw, n) == 0;
}

/* Printable, bounded copy of a token for messages. */
static const char *tok_show(const tok *t, char *buf, size_t cap)
{
	size_t i, o = 0;

	for (i = 0; i < t->n && o + 8 < cap; i++) {
		unsigned char c = (unsigned char)t->s[i];
		if (i >= 40) {
			memcpy(buf + o, "...", 3);
			o += 3;
			break;
		}
		if (c >= 0x20 && c < 0x7f)
			buf[o++] = (char)c;
		else
			o += (size_t)snprintf(buf + o, cap - o, "\\x%02x", c);
	}
	buf[o] = 0;
	return buf;
}

#define SHOW(t) tok_show((t), showbuf, sizeof showbuf)

static int lx_fail(lexer *lx, int code, int line, const char *fmt, ...)
	__attribute__((format(printf, 4, 5)));

static int lx_fail(lexer *lx, int code, int line, const char *fmt, ...)
{
	char what[RT_ERR_LEN];
	va_list ap;

	va_start(ap, fmt);
	vsnprintf(what, sizeof what, fmt, ap);
	va_end(ap);
	return rt_err_set(lx->err, code, "%s:%d: %s", lx->name, line, what);
}

/* Finite decimal: [+-]? (D+ [. D*] | . D+) ([eE] [+-]? D+)? . The grammar
 * check comes first so strtod's extras (nan, inf, hex, leading space) can
 * never get through. */
static int lx_number(lexer *lx, const tok *t, const char *what, double *out)
{
	char buf[128], showbuf[64];
	size_t i = 0, before = 0, after = 0;
	const char *s = t->s;
	char *endp;
	double v;

	if (i < t->n && (s[i] == '+' || s[i] == '-'))
		i++;
	while (i < t->n && s[i] >= '0' && s[i] <= '9')
		i++, before++;
	if (i < t->n && s[i] == '.') {
		i++;
		while (i < t->n && s[i] >= '0' && s[i] <= '9')
			i++, after++;
	}
	if (before + after == 0)
		goto bad;
	if (i < t->n && (s[i] == 'e' || s[i] == 'E')) {
		size_t exp = 0;
		i++;
		if (i < t->n && (s[i] == '+' || s[i] == '-'))
			i++;
		while (i < t->n && s[i] >= '0' && s[i] <= '9')
			i++, exp++;
		if (exp == 0)
			goto bad;
	}
	if (i != t->n)
		goto bad;
	if (t->n >= sizeof buf)
		return lx_fail(lx, RT_ERR_PARSE, t->line,
			       "%s: number too long: '%s'", what, SHOW(t));
	memcpy(buf, s, t->n);
	buf[t->n] = 0;
	v = strtod_l(buf, &endp, lx->cloc);
	/* Underflow to a denormal or zero is fine; overflow is not. */
	if (*endp || !isfinite(v))
		return lx_fail(lx, RT_ERR_PARSE, t->line,
			       "%s: number out of range: '%s'", what, SHOW(t));
	if (fabs(v) > RT_BVH_MAX_ABS)
		return lx_fail(lx, RT_ERR_PARSE, t->line,
			       "%s: number out of range: '%s' (beyond +-%g, "
			       "RT_BVH_MAX_ABS)",
			       what, SHOW(t), RT_BVH_MAX_ABS);
	*out = v;
	return 0;
bad:
	return lx_fail(lx, RT_ERR_PARSE, t->line, "%s: bad number '%s'", what,
		       SHOW(t));
}

/* Unsigned decimal integer (digits only) up to max; -1 if not one, -2 if
 * larger than max. */
static long tok_uint(const tok *t, long max)
{
	long v = 0;
	size_t i;

	if (t->n == 0)
		return -1;
	for (i = 0; i < t->n; i++) {
		if (t->s[i] < '0' || t->s[i] > '9')
			return -1;
		if (v > max)
			continue; /* keep checking the grammar */
		v = v * 10 + (t->s[i] - '0');
	}
	return v > max ? -2 : v;
}

/* Nothing but space may follow on this line. */
static int lx_expect_eol(lexer *lx, const char *after)
{
	char showbuf[64];
	tok t;

	if (!lx_next_inline(lx, &t))
		return 0;
	return lx_fail(lx, RT_ERR_PARSE, t.line, "unexpected '%s' after %s",
		       SHOW(&t), after);
}

/* ---- HIERARCHY ------------------------------------------------------- */

static const char *const chan_names[6] = {
	"Xposition", "Yposition", "Zposition",
	"Xrotation", "Yrotation", "Zrotation",
};

static int read_offset(lexer *lx, const tok *kw, double o[3])
{
	tok t;
	int k;

	for (k = 0; k < 3; k++) {
		int rc;
		if (!lx_next_inline(lx, &t))
			return lx_fail(lx, RT_ERR_PARSE, kw->line,
				       "OFFSET needs 3 numbers, found %d", k);
		rc = lx_number(lx, &t, "OFFSET", &o[k]);
		if (rc)
			return rc;
	}
	return lx_expect_eol(lx, "OFFSET");
}

static int read_channels(lexer *lx, const tok *kw, rt_joint *j)
{
	char showbuf[64];
	tok t, names[6];
	long count;
	int found = 0, k;

	if (!lx_next_inline(lx, &t))
		return lx_fail(lx, RT_ERR_PARSE, kw->line,
			       "CHANNELS without a count");
	count = tok_uint(&t, 1000);
	if (count == -1)
		return lx_fail(lx, RT_ERR_PARSE, t.line,
			       "bad CHANNELS count '%s'", SHOW(&t));
	if (count < 0 || count > 6)
		return lx_fail(lx, RT_ERR_PARSE, t.line,
			       "CHANNELS count %s is more than 6", SHOW(&t));
	while (lx_next_inline(lx, &t)) {
		if (found < 6)
			names[found] = t;
		found++;
	}
	if (found != count)
		return lx_fail(lx, RT_ERR_PARSE, kw->line,
			       "CHANNELS says %ld but lists %d channel names",
			       count, found);
	for (k = 0; k < found; k++) {
		int c, m;
		for (c = 0; c < 6; c++)
			if (tok_is(&names[k], chan_names[c]))
				break;
		if (c == 6)
			return lx_fail(lx, RT_ERR_PARSE, names[k].line,
				       "unknown channel name '%s'",
				       SHOW(&names[k]));
		/* A repeated rotation axis is a (weird but meaningful)
		 * Euler sequence; a repeated position axis is a mistake. */
		for (m = 0; m < k && c <= RT_CH_ZPOS; m++)
			if (j->chan[m] == c)
				return lx_fail(lx, RT_ERR_PARSE, names[k].line,
					       "duplicate channel '%s'",
					       SHOW(&names[k]));
		j->chan[k] = (unsigned char)c;
	}
	j->nchan = found;
	return 0;
}

static int parse_end_site(lexer *lx, const tok *kw, rt_joint *j)
{
	char showbuf[64];
	int have_offset = 0, rc;
	tok t;

	if (!lx_next_inline(lx, &t) || !tok_is(&t, "Site"))
		return lx_fail(lx, RT_ERR_PARSE, kw->line,
			       "expected 'End Site'");
	if (j->has_end)
		return lx_fail(lx, RT_ERR_PARSE, kw->line,
			       "joint '%s' has more than one End Site",
			       j->name);
	if ((rc = lx_expect_eol(lx, "End Site")))
		return rc;
	if (!lx_next(lx, &t))
		return lx_fail(lx, RT_ERR_PARSE, lx_eof_line(lx),
			       "unexpected end of file: expected '{' after "
			       "End Site");
	if (!tok_is(&t, "{"))
		return lx_fail(lx, RT_ERR_PARSE, t.line,
			       "expected '{' after End Site, found '%s'",
			       SHOW(&t));
	for (;;) {
		if (!lx_next(lx, &t))
			return lx_fail(lx, RT_ERR_PARSE, lx_eof_line(lx),
				       "unexpected end of file in End Site "
				       "of '%s' (missing '}')",
				       j->name);
		if (tok_is(&t, "}"))
			break;
		if (tok_is(&t, "OFFSET") && !have_offset) {
			if ((rc = read_offset(lx, &t, j->end_offset)))
				return rc;
			have_offset = 1;
			continue;
		}
		return lx_fail(lx, RT_ERR_PARSE, t.line,
			       "unexpected '%s' in End Site of '%s'",
			       SHOW(&t), j->name);
	}
	if (!have_offset)
		return lx_fail(lx, RT_ERR_PARSE, t.line,
			       "End Site of '%s' has no OFFSET", j->name);
	j->has_end = 1;
	return 0;
}

/* Parse "NAME {" ... "}" after the ROOT/JOINT keyword kw. */
static int parse_joint(lexer *lx, const tok *kw, rt_skeleton *s, int parent)
{
	char showbuf[64], name[RT_NAME_LEN];
	int idx, have_offset = 0, have_chan = 0, brace = 0, rc;
	size_t len = 0;
	rt_joint *j;
	tok t;

	/* Name: the rest of the line, words joined by one space; a trailing
	 * "{" on the same line opens the block. */
	while (lx_next_inline(lx, &t)) {
		if (tok_is(&t, "{") && lx_at_eol(lx)) {
			brace = 1;
			break;
		}
		for (size_t i = 0; i < t.n; i++)
			if ((unsigned char)t.s[i] < 0x20 || t.s[i] == 0x7f)
				return lx_fail(lx, RT_ERR_PARSE, kw->line,
					       "control character in joint "
					       "name '%s'",
					       SHOW(&t));
		if (len + (len > 0) + t.n >= RT_NAME_LEN)
			return lx_fail(lx, RT_ERR_LIMIT, kw->line,
				       "joint name longer than %d characters "
				       "(RT_NAME_LEN)",
				       RT_NAME_LEN - 1);
		if (len > 0)
			name[len++] = ' ';
		memcpy(name + len, t.s, t.n);
		len += t.n;
	}
	name[len] = 0;
	if (len == 0)
		return lx_fail(lx, RT_ERR_PARSE, kw->line, "%s without a name",
			       parent < 0 ? "ROOT" : "JOINT");
	/* "ROOT a { {": a name whose last word is "{" could not be written
	 * back (it would open the block) */
	if (name[len - 1] == '{' && (len == 1 || name[len - 2] == ' '))
		return lx_fail(lx, RT_ERR_PARSE, kw->line,
			       "joint name '%s' ends in '{'", name);
	if (rt_skel_find(s, name) >= 0)
		return lx_fail(lx, RT_ERR_PARSE, kw->line,
			       "duplicate joint name '%s'", name);
	if (s->njoints >= RT_MAX_JOINTS)
		return lx_fail(lx, RT_ERR_LIMIT, kw->line,
			       "more than %d joints (RT_MAX_JOINTS)",
			       RT_MAX_JOINTS);
	idx = s->njoints++;
	j = &s->joints[idx];
	memset(j, 0, sizeof *j);
	memcpy(j->name, name, len + 1);
	j->parent = parent;

	if (!brace) {
		if (!lx_next(lx, &t))
			return lx_fail(lx, RT_ERR_PARSE, lx_eof_line(lx),
				       "unexpected end of file: expected '{' "
				       "after '%s'",
				       name);
		if (!tok_is(&t, "{"))
			return lx_fail(lx, RT_ERR_PARSE, t.line,
				       "expected '{' after '%s', found '%s'",
				       name, SHOW(&t));
	}
	for (;;) {
		/* j may not move: joints[] is a fixed array. */
		if (!lx_next(lx, &t))
			return lx_fail(lx, RT_ERR_PARSE, lx_eof_line(lx),
				       "unexpected end of file in joint '%s' "
				       "(missing '}')",
				       j->name);
		if (tok_is(&t, "}"))
			break;
		if (tok_is(&t, "OFFSET")) {
			if (have_offset)
				return lx_fail(lx, RT_ERR_PARSE, t.line,
					       "joint '%s' has a second OFFSET",
					       j->name);
			if ((rc = read_offset(lx, &t, j->offset)))
				return rc;
			have_offset = 1;
		} else if (tok_is(&t, "CHANNELS")) {
			if (have_chan)
				return lx_fail(lx, RT_ERR_PARSE, t.line,
					       "joint '%s' has a second "
					       "CHANNELS",
					       j->name);
			if ((rc = read_channels(lx, &t, j)))
				return rc;
			have_chan = 1;
		} else if (tok_is(&t, "JOINT")) {
			if ((rc = parse_joint(lx, &t, s, idx)))
				return rc;
		} else if (tok_is(&t, "End")) {
			if ((rc = parse_end_site(lx, &t, j)))
				return rc;
		} else if (tok_is(&t, "MOTION") || tok_is(&t, "ROOT")) {
			return lx_fail(lx, RT_ERR_PARSE, t.line,
				       "unbalanced braces: '%s' inside joint "
				       "'%s' (missing '}')",
				       SHOW(&t), j->name);
		} else {
			return lx_fail(lx, RT_ERR_PARSE, t.line,
				       "unexpected '%s' in joint '%s'",
				       SHOW(&t), j->name);
		}
	}
	if (!have_offset)
		return lx_fail(lx, RT_ERR_PARSE, kw->line,
			       "joint '%s' has no OFFSET", j->name);
	return 0;
}

/* ---- MOTION ---------------------------------------------------------- */

/* "KEY VALUE" on one line; the keyword tokens were matched by the caller
 * and the value is left in *v. */
static int read_header_value(lexer *lx, const tok *kw, const char *key,
			     tok *v)
{
	if (!lx_next_inline(lx, v))
		return lx_fail(lx, RT_ERR_PARSE, kw->line, "'%s' without a value",
			       key);
	return lx_expect_eol(lx, key);
}

static int parse_motion(lexer *lx, const tok *mkw, rt_bvh *b)
{
	char showbuf[64];
	int nch = b->skel.nchannels, rc, extra_line = 0;
	long nframes, nlines = 0;
	size_t want, room, cap;
	lexer scan;
	tok t, v;

	if (!lx_next(lx, &t))
		return lx_fail(lx, RT_ERR_PARSE, mkw->line,
			       "unexpected end of file: expected 'Frames:'");
	if (!tok_is(&t, "Frames:"))
		return lx_fail(lx, RT_ERR_PARSE, t.line,
			       "expected 'Frames:', found '%s'", SHOW(&t));
	if ((rc = read_header_value(lx, &t, "Frames:", &v)))
		return rc;
	nframes = tok_uint(&v, RT_BVH_MAX_FRAMES);
	if (nframes == -1)
		return lx_fail(lx, RT_ERR_PARSE, v.line, "bad frame count '%s'",
			       SHOW(&v));
	if (nframes == -2)
		return lx_fail(lx, RT_ERR_LIMIT, v.line,
			       "Frames: %s is more than %d (RT_BVH_MAX_FRAMES)",
			       SHOW(&v), RT_BVH_MAX_FRAMES);

	if (!lx_next(lx, &t))
		return lx_fail(lx, RT_ERR_PARSE, lx_eof_line(lx),
			       "unexpected end of file: expected 'Frame Time:'");
	if (!tok_is(&t, "Frame") || !lx_next_inline(lx, &v) ||
	    !tok_is(&v, "Time:"))
		return lx_fail(lx, RT_ERR_PARSE, t.line,
			       "expected 'Frame Time:', found '%s'", SHOW(&t));
	if ((rc = read_header_value(lx, &t, "Frame Time:", &v)))
		return rc;
	if ((rc = lx_number(lx, &v, "Frame Time", &b->frame_time)))
		return rc;
	if (!(b->frame_time > 0))
		return lx_fail(lx, RT_ERR_PARSE, v.line,
			       "Frame Time must be positive, found '%s'",
			       SHOW(&v));
	if (b->frame_time < RT_BVH_MIN_FRAME_TIME ||
	    b->frame_time > RT_BVH_MAX_FRAME_TIME)
		return lx_fail(lx, RT_ERR_PARSE, v.line,
			       "Frame Time '%s' is out of range (%g to %g "
			       "seconds)",
			       SHOW(&v), RT_BVH_MIN_FRAME_TIME,
			       RT_BVH_MAX_FRAME_TIME);

	/* Count the motion lines before allocating, so a lying "Frames:"
	 * line costs nothing and a short file gets one clear message. */
	scan = *lx;
	while (lx_next(&scan, &t)) {
		if (++nlines == nframes + 1)
			extra_line = t.line;
		while (lx_next_inline(&scan, &t))
			;
	}
	if (nlines < nframes)
		return lx_fail(lx, RT_ERR_PARSE, lx_eof_line(&scan),
			       "truncated: Frames says %ld but only %ld motion "
			       "lines",
			       nframes, nlines);
	if (nlines > nframes)
		return lx_fail(lx, RT_ERR_PARSE, extra_line,
			       "Frames says %ld but there are %ld motion lines",
			       nframes, nlines);

	/* What the file can hold bounds what it makes us allocate: a value
	 * takes at least two bytes (a digit and the space or line end after
	 * it; the very last one may lack the line end), so a file that
	 * claims more values than (bytes left + 1) / 2 is wrong somewhere,
	 * and the parse below finds where before it stores more than that.
	 * Without this, 2.4 MB of "0" lines under a 768-channel hierarchy
	 * and "Frames: 1200000" asked for 7.4 GB. */
	want = (size_t)nframes * (size_t)nch;
	room = ((size_t)(lx->end - lx->p) + 1) / 2;
	cap = want < room ? want : room;
	b->nframes = (int)nframes;
	if (cap > 0) {
		b->motion = malloc(cap * sizeof *b->motion);
		if (!b->motion)
			return lx_fail(lx, RT_ERR_NOMEM, mkw->line,
				       "out of memory for %ld frames", nframes);
	}
	for (long f = 0; f < nframes; f++) {
		size_t at = (size_t)f * (size_t)nch;
		int found = 0, line;

		lx_next(lx, &t); /* exists: counted above */
		line = t.line;
		do {
			double x;
			if ((rc = lx_number(lx, &t, "motion", &x)))
				return rc;
			/* at + found < cap always holds for a row that is
			 * not too long (see above); the test keeps it so */
			if (found < nch && at + (size_t)found < cap)
				b->motion[at + (size_t)found] = x;
			found++;
		} while (lx_next_inline(lx, &t));
		if (found != nch)
			return lx_fail(lx, RT_ERR_PARSE, line,
				       "frame %ld: expected %d values, found %d",
				       f, nch, found); /* f is 0-based */
	}
	if (want > cap) /* cannot happen: every row was complete */
		return lx_fail(lx, RT_ERR_PARSE, mkw->line,
			       "motion shorter than its frames");
	return 0;
}

/* ---- entry points ---------------------------------------------------- */

/* need_motion: 1 requires MOTION, 0 allows its absence, -1 stops at the
 * MOTION keyword without reading it (rt_bvh_load_skeleton). */
static int parse(const char *name, const char *text, size_t len,
		 int need_motion, rt_bvh *b, rt_err *err)
{
	char showbuf[64];
	rt_skeleton *s = &b->skel;
	lexer lx = { .name = name, .start = text, .p = text,
		     .end = text + len, .line = 1, .err = err };
	int rc, k, base = 0;
	tok t;

	/* A UTF-8 byte order mark is noise some Windows tools add. */
	if (len >= 3 && memcmp(text, "\xef\xbb\xbf", 3) == 0)
		lx.p += 3;
	lx.cloc = newlocale(LC_NUMERIC_MASK, "C", (locale_t)0);
	if (lx.cloc == (locale_t)0)
		return rt_err_set(err, RT_ERR_NOMEM, "%s:1: cannot create the C "
				  "locale", name);

	if (!lx_next(&lx, &t)) {
		rc = lx_fail(&lx, RT_ERR_PARSE, 1, "empty file");
		goto out;
	}
	if (!tok_is(&t, "HIERARCHY")) {
		rc = lx_fail(&lx, RT_ERR_PARSE, t.line,
			     "expected HIERARCHY, found '%s'", SHOW(&t));
		goto out;
	}
	if ((rc = lx_expect_eol(&lx, "HIERARCHY")))
		goto out;
	if (!lx_next(&lx, &t)) {
		rc = lx_fail(&lx, RT_ERR_PARSE, lx_eof_line(&lx),
			     "unexpected end of file: expected ROOT");
		goto out;
	}
	if (!tok_is(&t, "ROOT")) {
		rc = lx_fail(&lx, RT_ERR_PARSE, t.line,
			     "expected ROOT, found '%s'", SHOW(&t));
		goto out;
	}
	if ((rc = parse_joint(&lx, &t, s, -1)))
		goto out;
	for (k = 0; k < s->njoints; k++) {
		s->joints[k].chan_base = base;
		base += s->joints[k].nchan;
	}
	s->nchannels = base;

	if (!lx_next(&lx, &t)) {
		if (need_motion > 0)
			rc = lx_fail(&lx, RT_ERR_PARSE, lx_eof_line(&lx),
				     "no MOTION section");
		goto out;
	}
	if (tok_is(&t, "ROOT")) {
		rc = lx_fail(&lx, RT_ERR_PARSE, t.line,
			     "more than one ROOT is not supported");
		goto out;
	}
	if (tok_is(&t, "}")) {
		rc = lx_fail(&lx, RT_ERR_PARSE, t.line, "unbalanced '}'");
		goto out;
	}
	if (!tok_is(&t, "MOTION")) {
		rc = lx_fail(&lx, RT_ERR_PARSE, t.line,
			     "expected MOTION after the hierarchy, found '%s'",
			     SHOW(&t));
		goto out;
	}
	if (need_motion < 0)
		goto out;
	if ((rc = lx_expect_eol(&lx, "MOTION")))
		goto out;
	rc = parse_motion(&lx, &t, b);
out:
	freelocale(lx.cloc);
	return rc;
}

int rt_bvh_parse(const char *name, const char *text, size_t len,
		 int need_motion, rt_bvh *out, rt_err *err)
{
	int rc;

	memset(out, 0, sizeof *out);
	rc = parse(name, text, len, need_motion ? 1 : 0, out, err);
	if (rc)
		rt_bvh_free(out);
	return rc;
}

/* Read all of path into a malloc'ed buffer. Chunked reads rather than
 * fstat so pipes and /proc-like files work too. */
static int slurp(const char *path, char **buf, size_t *len, rt_err *err)
{
	FILE *f = fopen(path, "rb");
	size_t cap = 0, n = 0;
	char *p = NULL;

	*buf = NULL;
	*len = 0;
	if (!f)
		return rt_err_set(err, RT_ERR_IO, "%s: cannot open: %s", path,
				  strerror(errno));
	for (;;) {
		size_t got;
		if (n == cap) {
			char *np;
			if (cap >= RT_BVH_MAX_FILE) {
				free(p);
				fclose(f);
				return rt_err_set(err, RT_ERR_LIMIT,
						  "%s: file larger than %zu "
						  "bytes",
						  path, RT_BVH_MAX_FILE);
			}
			cap = cap ? 2 * cap : 1 << 16;
			np = realloc(p, cap);
			if (!np) {
				free(p);
				fclose(f);
				return rt_err_set(err, RT_ERR_NOMEM,
						  "%s: out of memory reading "
						  "the file",
						  path);
			}
			p = np;
		}
		got = fread(p + n, 1, cap - n, f);
		n += got;
		if (got == 0)
			break;
	}
	if (ferror(f)) {
		int e = errno;
		free(p);
		fclose(f);
		return rt_err_set(err, RT_ERR_IO, "%s: read error: %s", path,
				  strerror(e));
	}
	fclose(f);
	*buf = p;
	*len = n;
	return 0;
}

int rt_bvh_load(const char *path, rt_bvh *out, rt_err *err)
{
	char *text;
	size_t len;
	int rc;

	memset(out, 0, sizeof *out);
	if ((rc = slurp(path, &text, &len, err)))
		return rc;
	rc = rt_bvh_parse(path, text, len, 1, out, err);
	free(text);
	return rc;
}

int rt_bvh_load_skeleton(const char *path, rt_skeleton *out, rt_err *err)
{
	rt_bvh *b;
	char *text;
	size_t len;
	int rc;

	memset(out, 0, sizeof *out);
	if ((rc = slurp(path, &text, &len, err)))
		return rc;
	b = calloc(1, sizeof *b);
	if (!b) {
		free(text);
		return rt_err_set(err, RT_ERR_NOMEM, "%s: out of memory", path);
	}
	rc = parse(path, text, len, -1, b, err);
	if (!rc)
		*out = b->skel;
	rt_bvh_free(b);
	free(b);
	free(text);
	return rc;
}

void rt_bvh_free(rt_bvh *b)
{
	if (!b)
		return;
	free(b->motion);
	memset(b, 0, sizeof *b);
}

/* ---- writer ---------------------------------------------------------- */

/* Depth-first order of the joints (children in index order). It equals
 * index order for anything the reader produced, but a skeleton built
 * another way (parents before children, breadth first) still writes a
 * valid file: motion columns are emitted in this order too. */
static int dfs_order(const rt_skeleton *s, int *order, int *depth)
{
	int stack[RT_MAX_JOINTS], sp = 0, n = 0, i;

	stack[sp++] = 0;
	depth[0] = 0;
	while (sp > 0) {
		int j = stack[--sp];
		order[n++] = j;
		/* push children in reverse so the lowest index pops first */
		for (i = s->njoints - 1; i > j; i--) {
			if (s->joints[i].parent == j) {
				depth[i] = depth[j] + 1;
				stack[sp++] = i;
			}
		}
	}
	return n;
}

static void indent(FILE *f, int depth)
{
	while (depth-- > 0)
		fputc('\t', f);
}

static void write_close(FILE *f, int depth)
{
	indent(f, depth);
	fputs("}\n", f);
}

static const char *chan_label(int c)
{
	return c >= 0 && c < 6 ? chan_names[c] : "?";
}

/* A joint name the reader gives back unchanged: words of printable bytes
 * separated by single spaces, the last word not "{" (which would open the
 * block). */
static int name_canonical(const char *name)
{
	size_t n = strnlen(name, RT_NAME_LEN);

	if (n == 0 || n >= RT_NAME_LEN || name[0] == ' ' || name[n - 1] == ' ')
		return 0;
	for (size_t i = 0; i < n; i++) {
		unsigned char c = (unsigned char)name[i];
		if (c < 0x20 || c == 0x7f || (c == ' ' && name[i + 1] == ' '))
			return 0;
	}
	if (name[n - 1] == '{' && (n == 1 || name[n - 2] == ' '))
		return 0;
	return 1;
}

static int value_ok(double v)
{
	return isfinite(v) && fabs(v) <= RT_BVH_MAX_ABS;
}

static int check_skeleton(const rt_skeleton *s, rt_err *err)
{
	int i, k;

	if (s->njoints < 1 || s->njoints > RT_MAX_JOINTS)
		return rt_err_set(err, RT_ERR_INVALID, "%d joints (1 to %d)",
				  s->njoints, RT_MAX_JOINTS);
	if (s->joints[0].parent != -1)
		return rt_err_set(err, RT_ERR_INVALID,
				  "joint 0 is not the root");
	for (i = 0; i < s->njoints; i++) {
		const rt_joint *j = &s->joints[i];
		if (!name_canonical(j->name))
			return rt_err_set(err, RT_ERR_INVALID,
					  "joint %d: name is not a BVH joint "
					  "name (empty, control characters, "
					  "leading, trailing or double spaces, "
					  "or ending in '{')",
					  i);
		for (k = 0; k < i; k++)
			if (!strcmp(s->joints[k].name, j->name))
				return rt_err_set(err, RT_ERR_INVALID,
						  "duplicate joint name '%s'",
						  j->name);
		if (i > 0 && (j->parent < 0 || j->parent >= i))
			return rt_err_set(err, RT_ERR_INVALID,
					  "joint '%s': parent %d is not an "
					  "earlier joint",
					  j->name, j->parent);
		if (j->nchan < 0 || j->nchan > 6 || j->chan_base < 0 ||
		    j->chan_base + j->nchan > s->nchannels)
			return rt_err_set(err, RT_ERR_INVALID,
					  "joint '%s': channels out of range",
					  j->name);
		for (k = 0; k < j->nchan; k++) {
			if (j->chan[k] > RT_CH_ZROT)
				return rt_err_set(err, RT_ERR_INVALID,
						  "joint '%s': unknown channel",
						  j->name);
			/* the reader refuses a repeated position axis */
			for (int m = 0; m < k && j->chan[k] <= RT_CH_ZPOS; m++)
				if (j->chan[m] == j->chan[k])
					return rt_err_set(err, RT_ERR_INVALID,
							  "joint '%s': duplicate "
							  "channel %s",
							  j->name,
							  chan_label(j->chan[k]));
		}
		for (k = 0; k < 3; k++)
			if (!value_ok(j->offset[k]) ||
			    (j->has_end && !value_ok(j->end_offset[k])))
				return rt_err_set(err, RT_ERR_INVALID,
						  "joint '%s': OFFSET not finite "
						  "or beyond +-%g",
						  j->name, RT_BVH_MAX_ABS);
	}
	return 0;
}

/* The values of one row; f is the frame for messages. */
static int check_row(const rt_skeleton *s, const double *row, long f,
		     rt_err *err)
{
	for (int i = 0; i < s->njoints; i++) {
		const rt_joint *j = &s->joints[i];
		for (int k = 0; k < j->nchan; k++) {
			double v = row[j->chan_base + k];
			if (!value_ok(v))
				return rt_err_set(err, RT_ERR_INVALID,
						  "frame %ld, joint '%s', %s: "
						  "%g is %s",
						  f, j->name,
						  chan_label(j->chan[k]), v,
						  isfinite(v) ? "beyond +-1e9 "
						  "(RT_BVH_MAX_ABS)"
							      : "not finite");
		}
	}
	return 0;
}

static int check_time(double frame_time, rt_err *err)
{
	if (!(frame_time >= RT_BVH_MIN_FRAME_TIME &&
	      frame_time <= RT_BVH_MAX_FRAME_TIME))
		return rt_err_set(err, RT_ERR_INVALID,
				  "Frame Time %g is out of range (%g to %g "
				  "seconds)",
				  frame_time, RT_BVH_MIN_FRAME_TIME,
				  RT_BVH_MAX_FRAME_TIME);
	return 0;
}

int rt_bvh_write_check(const rt_skeleton *s, const double *motion, int nframes,
		       double frame_time, rt_err *err)
{
	rt_err dummy;
	int rc;

	if (!err)
		err = &dummy;
	if ((rc = check_skeleton(s, err)) || (rc = check_time(frame_time, err)))
		return rc;
	if (nframes < 0 || nframes > RT_BVH_MAX_FRAMES)
		return rt_err_set(err, RT_ERR_INVALID,
				  "%d frames (0 to %d, RT_BVH_MAX_FRAMES)",
				  nframes, RT_BVH_MAX_FRAMES);
	if (nframes > 0 && s->nchannels > 0 && !motion)
		return rt_err_set(err, RT_ERR_INVALID, "no motion");
	for (long f = 0; f < nframes && s->nchannels > 0; f++)
		if ((rc = check_row(s, motion + f * s->nchannels, f, err)))
			return rc;
	return 0;
}

/* The shortest %.*g that reads back as exactly v (frame times: once a
 * file, so the loop's cost does not matter). */
static void shortest(char *buf, size_t cap, double v, locale_t cloc)
{
	for (int p = 1; p <= 17; p++) {
		snprintf(buf, cap, "%.*g", p, v);
		if (strtod_l(buf, NULL, cloc) == v)
			return;
	}
}

static int with_c_locale(locale_t *cloc, locale_t *old)
{
	/* fprintf's decimal point follows LC_NUMERIC: pin "C" for this
	 * thread while writing. */
	*cloc = newlocale(LC_NUMERIC_MASK, "C", (locale_t)0);
	if (*cloc == (locale_t)0)
		return RT_ERR_NOMEM;
	*old = uselocale(*cloc);
	return 0;
}

static void end_c_locale(locale_t cloc, locale_t old)
{
	uselocale(old);
	freelocale(cloc);
}

static void write_hierarchy(FILE *f, const rt_skeleton *s, const int *order,
			    const int *depth, int n)
{
	int i, k;

	fputs("HIERARCHY\n", f);
	for (i = 0; i < n; i++) {
		const rt_joint *j = &s->joints[order[i]];
		int d = depth[order[i]];

		indent(f, d);
		fprintf(f, "%s %s\n", i == 0 ? "ROOT" : "JOINT", j->name);
		indent(f, d);
		fputs("{\n", f);
		indent(f, d + 1);
		fprintf(f, "OFFSET %.6f %.6f %.6f\n", j->offset[0],
			j->offset[1], j->offset[2]);
		indent(f, d + 1);
		fprintf(f, "CHANNELS %d", j->nchan);
		for (k = 0; k < j->nchan; k++)
			fprintf(f, " %s", chan_names[j->chan[k]]);
		fputc('\n', f);
		if (j->has_end) {
			indent(f, d + 1);
			fputs("End Site\n", f);
			indent(f, d + 1);
			fputs("{\n", f);
			indent(f, d + 2);
			fprintf(f, "OFFSET %.6f %.6f %.6f\n", j->end_offset[0],
				j->end_offset[1], j->end_offset[2]);
			write_close(f, d + 1);
		}
		/* Close this joint and every ancestor the next joint in
		 * DFS order is not under. */
		{
			int next = i + 1 < n ? depth[order[i + 1]] : 0;
			for (k = d; k >= next; k--)
				write_close(f, k);
		}
	}
}

/* %.6f: what Blender and the CMU conversions use; exact for the 4- and
 * 6-decimal CMU data, absolute 5e-7 for everything else; at most 18
 * characters for |v| <= RT_BVH_MAX_ABS. */
static void write_row(FILE *f, const rt_skeleton *s, const int *order, int n,
		      const double *row)
{
	int first = 1;

	for (int i = 0; i < n; i++) {
		const rt_joint *j = &s->joints[order[i]];
		for (int k = 0; k < j->nchan; k++) {
			fprintf(f, first ? "%.6f" : " %.6f",
				row[j->chan_base + k]);
			first = 0;
		}
	}
	fputc('\n', f);
}

int rt_bvh_write(FILE *f, const rt_skeleton *s, const double *motion,
		 int nframes, double frame_time)
{
	int order[RT_MAX_JOINTS], depth[RT_MAX_JOINTS];
	char ft[40];
	locale_t cloc, old;
	int n;

	if (rt_bvh_write_check(s, motion, nframes, frame_time, NULL))
		return RT_ERR_INVALID;
	n = dfs_order(s, order, depth);
	if (with_c_locale(&cloc, &old))
		return RT_ERR_NOMEM;
	write_hierarchy(f, s, order, depth, n);
	shortest(ft, sizeof ft, frame_time, cloc);
	fprintf(f, "MOTION\nFrames: %d\nFrame Time: %s\n", nframes, ft);
	for (long fr = 0; fr < nframes; fr++)
		write_row(f, s, order, n, motion + fr * s->nchannels);
	end_c_locale(cloc, old);
	return ferror(f) ? RT_ERR_IO : 0;
}

int rt_bvh_format_count(char *buf, long nframes)
{
	if (nframes < 0 || nframes > RT_BVH_MAX_FRAMES)
		return -1;
	snprintf(buf, RT_BVH_COUNT_WIDTH + 1, "%-*ld", RT_BVH_COUNT_WIDTH,
		 nframes);
	return 0;
}

int rt_bvh_format_time(char *buf, double frame_time)
{
	char t[40];
	locale_t cloc, old;

	if (check_time(frame_time, NULL) || with_c_locale(&cloc, &old))
		return -1;
	shortest(t, sizeof t, frame_time, cloc);
	end_c_locale(cloc, old);
	if (strlen(t) > RT_BVH_TIME_WIDTH)
		return -1;
	snprintf(buf, RT_BVH_TIME_WIDTH + 1, "%-*s", RT_BVH_TIME_WIDTH, t);
	return 0;
}

int rt_bvh_write_header(FILE *f, const rt_skeleton *s, double frame_time,
			long *count_at, long *time_at)
{
	int order[RT_MAX_JOINTS], depth[RT_MAX_JOINTS];
	char cnt[RT_BVH_COUNT_WIDTH + 1], ft[RT_BVH_TIME_WIDTH + 1];
	locale_t cloc, old;
	long base;
	int n;

	if (check_skeleton(s, NULL) || rt_bvh_format_time(ft, frame_time) ||
	    rt_bvh_format_count(cnt, 0))
		return RT_ERR_INVALID;
	base = ftell(f);
	if (base < 0)
		return RT_ERR_IO;
	n = dfs_order(s, order, depth);
	if (with_c_locale(&cloc, &old))
		return RT_ERR_NOMEM;
	write_hierarchy(f, s, order, depth, n);
	fputs("MOTION\nFrames: ", f);
	*count_at = ftell(f);
	fprintf(f, "%s\nFrame Time: ", cnt);
	*time_at = ftell(f);
	fprintf(f, "%s\n", ft);
	end_c_locale(cloc, old);
	if (*count_at < 0 || *time_at < 0)
		return RT_ERR_IO;
	return ferror(f) ? RT_ERR_IO : 0;
}

int rt_bvh_write_frame(FILE *f, const rt_skeleton *s, const double *row)
{
	int order[RT_MAX_JOINTS], depth[RT_MAX_JOINTS];
	locale_t cloc, old;
	int n;

	if (check_skeleton(s, NULL) || check_row(s, row, 0, NULL))
		return RT_ERR_INVALID;
	n = dfs_order(s, order, depth);
	if (with_c_locale(&cloc, &old))
		return RT_ERR_NOMEM;
	write_row(f, s, order, n, row);
	end_c_locale(cloc, old);
	return ferror(f) ? RT_ERR_IO : 0;
}
