#include "rt_error.h"

#include <stdarg.h>
#include <stdio.h>

int rt_err_set(rt_err *err, int code, const char *fmt, ...)
{
	if (err) {
		va_list ap;
		va_start(ap, fmt);
		vsnprintf(err->msg, sizeof err->msg, fmt, ap);
		va_end(ap);
	}
	return code;
}

const char *rt_status_name(int code)
{
	switch (code) {
	case RT_OK: return "RT_OK";
	case RT_ERR_IO: return "RT_ERR_IO";
	case RT_ERR_PARSE: return "RT_ERR_PARSE";
	case RT_ERR_LIMIT: return "RT_ERR_LIMIT";
	case RT_ERR_MISMATCH: return "RT_ERR_MISMATCH";
	case RT_ERR_INVALID: return "RT_ERR_INVALID";
	case RT_ERR_NOMEM: return "RT_ERR_NOMEM";
	}
	return "RT_ERR_UNKNOWN";
}
