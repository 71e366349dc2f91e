#include "rd_config.h"

#include <errno.h>
#include <limits.h>
#include <math.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "rd_ini.h"
#include "rd_log.h"
#include "rd_settings.h"

_Static_assert(RD_DEV_NAME_LEN == RD_NAME_LEN, "device names are stream names");
_Static_assert(RD_DEV_PATH_LEN == RD_PATH_LEN, "one path length");

void rd_cli_init(rd_cli *c)
{
	memset(c, 0, sizeof *c);
}

static void copy(char *dst, size_t cap, const char *src)
{
	snprintf(dst, cap, "%s", src);
}


void rd_config_defaults(rd_config *c)
{
	memset(c, 0, sizeof *c);
	rd_settings_defaults(c); /* [daemon]: rd_settings.c */
	c->nprofiles = 1;
	copy(c->profiles[0].name, RD_NAME_LEN, RD_DEFAULT_PROFILE);
	rd_devcfg_defaults(&c->devices);
}

const rd_profile_def *rd_config_find_profile(const rd_config *c, const char *name)
{
	for (int i = 0; i < c->nprofiles; i++)
		if (!strcmp(c->profiles[i].name, name))
			return &c->profiles[i];
	return NULL;
}

const rd_profile_def *rd_config_profile_for(const rd_config *c, const char *stream)
{
	for (int i = 0; i < c->nrules; i++)
		if (!strcmp(c->rules[i].stream, stream)) {
			const rd_profile_def *p = rd_config_find_profile(c, c->rules[i].profile);
			if (p)
				return p;
		}
	return &c->profiles[0];
}

/* ------------------------------------------------------------- parsing */

typedef struct parse_ctx {
	rd_config *c;
	const char *path;
	int failed;
	char msg[RT_ERR_LEN];
} parse_ctx;

/* The reader stops at the first failure and names its line; the message
 * is kept from that failure. */
static int fail(parse_ctx *p, const char *fmt, const char *a, const char *b)
{
	if (!p->failed) {
		p->failed = 1;
		snprintf(p->msg, sizeof p->msg, fmt, a, b);
	}
	return 0;
}




static int valid_name(const char *s)
{
	size_t n = strlen(s);
	return n > 0 && n < RD_NAME_LEN;
}

static rd_profile_def *profile_slot(parse_ctx *p, const char *name)
{
	rd_config *c = p->c;
	for (int i = 0; i < c->nprofiles; i++)
		if (!strcmp(c->profiles[i].name, name))
			return &c->profiles[i];
	if (c->nprofiles >= RD_MAX_PROFILES)
		return NULL;
	rd_profile_def *d = &c->profiles[c->nprofiles++];
	memset(d, 0, sizeof *d);
	copy(d->name, RD_NAME_LEN, name);
	return d;
}

/* "scale = LeftForeArm=1.35 RightForeArm=1.35": split on blanks. Each
 * item is checked for its form here; whether NAME matches a joint is only
 * known once a skeleton is there (rd_profile.c). */
static int add_scales(parse_ctx *p, rd_profile_def *d, const char *v)
{
	char buf[2048];
	copy(buf, sizeof buf, v);
	char *save = NULL;
	for (char *t = strtok_r(buf, " \t", &save); t; t = strtok_r(NULL, " \t", &save)) {
		const char *eq = strrchr(t, '=');
		double f;
		if (!eq || eq == t || rd_parse_double(eq + 1, 1e-9, 1e9, &f))
			return fail(p, "[profile %s] scale: '%s' is not NAME=F with F > 0", d->name,
				    t);
		if (d->nscales >= RD_MAX_SCALES || strlen(t) >= RD_SCALE_LEN)
			return fail(p, "[profile %s] scale: too many or too long items (at '%s')",
				    d->name, t);
		copy(d->scales[d->nscales++], RD_SCALE_LEN, t);
	}
	return 1;
}

static int daemon_key(parse_ctx *p, const char *k, const char *v)
{
	int id = rd_setting_by_key(k);
	if (id < 0)
		return fail(p, "[daemon]: unknown key '%s'%s", k, "");
	char m[RT_ERR_LEN - 64];
	if (rd_setting_apply(p->c, id, v, m, sizeof m))
		return fail(p, "[daemon] %s: %s", k, m);
	return 1;
}

static int handler(void *user, const char *section, const char *k, const char *v)
{
	parse_ctx *p = user;
	if (p->failed)
		return 0;
	if (!strcmp(section, "daemon"))
		return daemon_key(p, k, v);
	if (!strncmp(section, "profile ", 8)) {
		const char *name = section + 8;
		while (*name == ' ')
			name++;
		if (!valid_name(name))
			return fail(p, "[%s]: profile name empty or longer than 63 bytes%s", section,
				    "");
		rd_profile_def *d = profile_slot(p, name);
		if (!d)
			return fail(p, "[%s]: more than 32 profiles%s", section, "");
		if (!strcmp(k, "target")) {
			if (strlen(v) >= RD_PATH_LEN)
				return fail(p, "[%s] target: path too long%s", section, "");
			copy(d->target, RD_PATH_LEN, v);
		} else if (!strcmp(k, "map")) {
			if (strlen(v) >= RD_PATH_LEN)
				return fail(p, "[%s] map: path too long%s", section, "");
			copy(d->map, RD_PATH_LEN, v);
		} else if (!strcmp(k, "scale")) {
			return add_scales(p, d, v);
		} else {
			return fail(p, "[%s]: unknown key '%s' (target, map, scale)", section, k);
		}
		return 1;
	}
	if (!strncmp(section, "stream ", 7)) {
		const char *name = section + 7;
		while (*name == ' ')
			name++;
		if (!valid_name(name))
			return fail(p, "[%s]: stream name empty or longer than 63 bytes%s", section,
				    "");
		if (strcmp(k, "profile"))
			return fail(p, "[%s]: unknown key '%s' (profile)", section, k);
		if (!valid_name(v))
			return fail(p, "[%s] profile: '%s' is not a profile name", section, v);
		rd_config *c = p->c;
		rd_stream_rule *r = NULL;
		for (int i = 0; i < c->nrules && !r; i++)
			if (!strcmp(c->rules[i].stream, name))
				r = &c->rules[i];
		if (!r) {
			if (c->nrules >= RD_MAX_RULES)
				return fail(p, "[%s]: more than 256 [stream] sections%s", section, "");
			r = &c->rules[c->nrules++];
			copy(r->stream, RD_NAME_LEN, name);
		}
		copy(r->profile, RD_NAME_LEN, v);
		return 1;
	}
	if (!strncmp(section, "vmc-out ", 8)) {
		const char *name = section + 8;
		while (*name == ' ')
			name++;
		if (!valid_name(name))
			return fail(p, "[%s]: name empty or longer than 63 bytes%s", section, "");
		rd_config *c = p->c;
		rd_vmc_out_def *o = NULL;
		for (int i = 0; i < c->nvmc_out && !o; i++)
			if (!strcmp(c->vmc_outs[i].name, name))
				o = &c->vmc_outs[i];
		if (!o) {
			if (c->nvmc_out >= RD_MAX_VMC_OUT)
				return fail(p, "[%s]: more than 8 [vmc-out] sections%s", section, "");
			o = &c->vmc_outs[c->nvmc_out++];
			memset(o, 0, sizeof *o);
			copy(o->name, RD_NAME_LEN, name);
			copy(o->to, sizeof o->to, RD_DEFAULT_VMC);
		}
		if (!strcmp(k, "to")) {
			char h[256], pt[16];
			rt_err e;
			if (strlen(v) >= sizeof o->to || rd_split_hostport(v, h, sizeof h, pt, sizeof pt, &e))
				return fail(p, "[%s] to: '%s' is not HOST:PORT", section, v);
			copy(o->to, sizeof o->to, v);
		} else if (!strcmp(k, "profile")) {
			if (!valid_name(v))
				return fail(p, "[%s] profile: '%s' is not a profile name", section, v);
			copy(o->profile, RD_NAME_LEN, v);
		} else if (!strcmp(k, "stream")) {
			if (!valid_name(v))
				return fail(p, "[%s] stream: '%s' is not a stream name", section, v);
			copy(o->stream, RD_NAME_LEN, v);
		} else {
			return fail(p, "[%s]: unknown key '%s' (to, profile, stream)", section, k);
		}
		return 1;
	}
	if (!strcmp(section, "devices") || !strncmp(section, "device ", 7)) {
		char m[RT_ERR_LEN];
		if (rd_devcfg_key(&p->c->devices, section, k, v, m, sizeof m))
			return fail(p, "%s%s", m, "");
		return 1;
	}
	return fail(p, "unknown section [%s] (daemon, profile NAME, stream NAME, vmc-out NAME, devices, device NAME)%s",
		    section, "");
}

/* The keys whose value is a list (blank-separated items), which may go
 * on over indented lines; every other key takes one value. */
static int list_key(const char *section, const char *k)
{
	if (!strncmp(section, "profile ", 8))
		return !strcmp(k, "scale");
	if (!strncmp(section, "device ", 7))
		return !strcmp(k, "nodes") || !strcmp(k, "anchors");
	return 0;
}

static int ini_entry(void *user, const char *section, const char *k, const char *v, int ncont,
		     char *msg, size_t cap)
{
	parse_ctx *p = user;
	if (ncont && !list_key(section, k)) {
		snprintf(msg, cap,
			 "[%s] %s: continued on %d indented line%s, but %s takes one value "
			 "(only scale, nodes and anchors are lists)",
			 section, k, ncont, ncont > 1 ? "s" : "", k);
		return -1;
	}
	if (!handler(p, section, k, v)) {
		snprintf(msg, cap, "%s", p->msg);
		return -1;
	}
	return 0;
}


static int check(const rd_config *c, rt_err *err)
{
	char h[256], pt[16];
	if (rd_split_hostport(c->listen, h, sizeof h, pt, sizeof pt, err))
		return RT_ERR_PARSE;
	for (int i = 0; i < c->nrules; i++)
		if (!rd_config_find_profile(c, c->rules[i].profile))
			return rt_err_set(err, RT_ERR_PARSE,
					  "[stream %s]: profile '%s' is not defined",
					  c->rules[i].stream, c->rules[i].profile);
	rt_err e;
	if (c->vmc_out[0] && rd_split_hostport(c->vmc_out, h, sizeof h, pt, sizeof pt, &e))
		return rt_err_set(err, RT_ERR_PARSE, "vmc_out (--vmc-out): %s", e.msg);
	for (int i = 0; i < c->nvmc_out; i++)
		if (c->vmc_outs[i].profile[0] && !rd_config_find_profile(c, c->vmc_outs[i].profile))
			return rt_err_set(err, RT_ERR_PARSE, "[vmc-out %s]: profile '%s' is not defined",
					  c->vmc_outs[i].name, c->vmc_outs[i].profile);
	for (int i = 0; i < c->nprofiles; i++)
		if (c->profiles[i].map[0] && !c->profiles[i].target[0])
			return rt_err_set(err, RT_ERR_PARSE,
					  "[profile %s]: map needs a target (a map pairs the sender's joints with another skeleton's)",
					  c->profiles[i].name);
	return rd_devcfg_check(&c->devices, err);
}

int rd_config_build(rd_config *c, const rd_cli *cli, rt_err *err)
{
	rd_config_defaults(c);
	const char *path = cli->config ? cli->config : RD_DEFAULT_CONFIG;
	FILE *f = fopen(path, "r");
	if (!f) {
		if (cli->config || errno != ENOENT)
			return rt_err_set(err, RT_ERR_IO, "%s: cannot open config: %s", path,
					  strerror(errno));
		/* no default file: the embedded defaults */
	} else {
		parse_ctx p = {.c = c, .path = path};
		int rc = rd_ini_parse(f, path, ini_entry, &p, err);
		fclose(f);
		if (rc)
			return rc;
	}

	for (int id = 0; id < RD_S_COUNT_; id++) {
		char m[RT_ERR_LEN - 64];
		if (cli->set[id] && rd_setting_apply(c, id, cli->set[id], m, sizeof m))
			return rt_err_set(err, RT_ERR_PARSE, "--%s: %s", rd_settings[id].flag, m);
	}
	if (cli->target || cli->map || cli->nscales) {
		/* --target/--map/--scale together are the default profile, as
		 * they are the whole target for the retarget tool */
		rd_profile_def *d = &c->profiles[0];
		memset(d, 0, sizeof *d);
		copy(d->name, RD_NAME_LEN, RD_DEFAULT_PROFILE);
		if (cli->map && !cli->target)
			return rt_err_set(err, RT_ERR_PARSE, "--map needs --target");
		if (cli->target) {
			if (strlen(cli->target) >= RD_PATH_LEN)
				return rt_err_set(err, RT_ERR_PARSE, "--target: path too long");
			copy(d->target, RD_PATH_LEN, cli->target);
		}
		if (cli->map) {
			if (strlen(cli->map) >= RD_PATH_LEN)
				return rt_err_set(err, RT_ERR_PARSE, "--map: path too long");
			copy(d->map, RD_PATH_LEN, cli->map);
		}
		for (int i = 0; i < cli->nscales; i++) {
			if (strlen(cli->scales[i]) >= RD_SCALE_LEN)
				return rt_err_set(err, RT_ERR_PARSE, "--scale: '%s' is too long",
						  cli->scales[i]);
			copy(d->scales[d->nscales++], RD_SCALE_LEN, cli->scales[i]);
		}
	}
	return check(c, err);
}
