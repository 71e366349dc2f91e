/* retargetd core: error codes.
 *
 * One negative enum for the whole library (libusb style). Functions that can
 * fail return 0 on success or a negative rt_status, and fill a caller-owned
 * rt_err with a human-readable message that names the file, the line and
 * what was wrong. No globals: every call is thread-safe.
 */
#ifndef RT_ERROR_H
#define RT_ERROR_H

#include <stddef.h>

typedef enum rt_status {
	RT_OK = 0,
	RT_ERR_IO = -1,	      /* file could not be opened, read or written */
	RT_ERR_PARSE = -2,    /* malformed input (BVH, map file, option) */
	RT_ERR_LIMIT = -3,    /* input exceeds a compiled-in limit */
	RT_ERR_MISMATCH = -4, /* two skeletons that cannot be paired */
	RT_ERR_INVALID = -5,  /* invalid argument (NaN, non-positive scale…) */
	RT_ERR_NOMEM = -6,    /* allocation failed (setup only, never per frame) */
} rt_status;

#define RT_ERR_LEN 512

/* A caller-owned error message. */
typedef struct rt_err {
	char msg[RT_ERR_LEN];
} rt_err;

/* Format a message into err (if non-NULL) and return code. */
int rt_err_set(rt_err *err, int code, const char *fmt, ...)
	__attribute__((format(printf, 3, 4)));

/* Short name of a status code ("RT_ERR_PARSE"). Never NULL. */
const char *rt_status_name(int code);

#endif
