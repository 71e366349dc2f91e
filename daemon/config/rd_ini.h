/* retargetd: the INI reader behind retargetd.conf.
 *
 * Why not libinih: Debian's libinih is built with fixed limits (a line of
 * 200 bytes, a section name of 50) and cuts what is longer without saying
 * so: the rest of a long line is parsed as a line of its own, a long
 * section name silently loses its tail, and an indented line is handed to
 * the handler as a new value of the key before it, so a list split over
 * lines kept only its last line. This reader has no such limits and never
 * drops a byte silently: what it cannot take is an error naming the file
 * and the line.
 *
 * The syntax (a superset of what libinih accepted for our files, with the
 * same meaning):
 *   - a UTF-8 byte order mark at the start is skipped; blanks around lines,
 *     keys and values are not significant;
 *   - "#" or ";" first on a line: a comment; " ;" (a blank, then ";")
 *     starts a comment at the end of a key or section line;
 *   - "[NAME]" starts a section (NAME exactly as written between the
 *     brackets, of any length); anything but a comment after "]" is an
 *     error;
 *   - "KEY = VALUE" (or "KEY: VALUE": the first "=" or ":" splits);
 *   - an indented line directly after a KEY line (or after another such
 *     line; comment lines may come between) continues that value: the
 *     handler gets the lines joined with one blank between them, once,
 *     with the number of continuation lines, and decides whether the key
 *     takes it (lists do; a path does not: an error);
 *   - a line longer than RD_INI_MAX_LINE bytes, a NUL byte or a line that
 *     is none of the above: an error.
 */
#ifndef RD_INI_H
#define RD_INI_H

#include <stddef.h>
#include <stdio.h>

#include "rt_error.h"

#define RD_INI_MAX_LINE 65536 /* bytes per line and per joined value */

/* One key: section ("" before the first section), key, the value (joined
 * when ncont > 0 continuation lines followed). Return 0 to go on, or -1
 * with a message in msg (cap bytes, without the file and line: the reader
 * adds "PATH:LINE: "). */
typedef int (*rd_ini_fn)(void *user, const char *section, const char *key, const char *value,
			 int ncont, char *msg, size_t cap);

/* Read f (named path in messages) to its end or to the first error.
 * 0, or RT_ERR_PARSE with "PATH:LINE: reason" in err (LINE: the key's line
 * for the handler's errors, else the offending line), or RT_ERR_NOMEM /
 * RT_ERR_IO. */
int rd_ini_parse(FILE *f, const char *path, rd_ini_fn fn, void *user, rt_err *err);

#endif
