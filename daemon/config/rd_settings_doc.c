/* rd-settings-doc: the man pages' option lists from the settings table
 * (rd_settings.c), between the markers
 *   .\" settings: begin ...
 *   .\" settings: end
 * of DIR/retargetd.8 (the options) and DIR/retargetd.conf.5 (the [daemon]
 * keys).
 *
 *   rd-settings-doc --check DIR [EXAMPLE]   exit 1, naming the page, if a list
 *                                  differs; with EXAMPLE (the commented
 *                                  default config), also if its [daemon]
 *                                  section misses a key, names one the table
 *                                  does not have, or shows a default that is
 *                                  not the table's ("key = DEFAULT"; a
 *                                  commented "#key = EXAMPLE" only for the
 *                                  settings that are off by default)
 *   rd-settings-doc --update DIR   rewrite the lists
 *   rd-settings-doc 8|5            print a list
 *
 * Built with the daemon, not installed; the man_settings test runs --check.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rd_settings.h"

#define BEGIN ".\\\" settings: begin"
#define END   ".\\\" settings: end"

static char *slurp(const char *path, size_t *n)
{
	FILE *f = fopen(path, "rb");
	if (!f)
		return NULL;
	char *buf = NULL;
	size_t cap = 0;
	FILE *m = open_memstream(&buf, &cap);
	char chunk[4096];
	size_t k;
	while ((k = fread(chunk, 1, sizeof chunk, f)) > 0)
		fwrite(chunk, 1, k, m);
	fclose(f);
	fclose(m);
	*n = cap;
	return buf;
}

/* 0 same, 1 differs (or rewritten), 2 error */
static int page(const char *dir, const char *name, int section, int update)
{
	char path[4096];
	snprintf(path, sizeof path, "%s/%s", dir, name);
	size_t n;
	char *text = slurp(path, &n);
	if (!text) {
		fprintf(stderr, "rd-settings-doc: %s: cannot read\n", path);
		return 2;
	}
	char *b = strstr(text, BEGIN), *e = b ? strstr(b, END) : NULL;
	char *bl = b ? strchr(b, '\n') : NULL;
	if (!b || !e || !bl || bl > e) {
		fprintf(stderr, "rd-settings-doc: %s: no '%s' ... '%s' lines\n", path, BEGIN, END);
		free(text);
		return 2;
	}
	char *gen = NULL;
	size_t gn = 0;
	FILE *m = open_memstream(&gen, &gn);
	rd_settings_man(m, section);
	fclose(m);
	const char *old = bl + 1;
	size_t on = (size_t)(e - old);
	int same = on == gn && !memcmp(old, gen, gn);
	int rc = same ? 0 : 1;
	if (!same && update) {
		FILE *f = fopen(path, "wb");
		if (!f) {
			fprintf(stderr, "rd-settings-doc: %s: cannot write\n", path);
			rc = 2;
		} else {
			fwrite(text, 1, (size_t)(old - text), f);
			fwrite(gen, 1, gn, f);
			fwrite(e, 1, n - (size_t)(e - text), f);
			fclose(f);
			printf("rd-settings-doc: %s rewritten\n", path);
		}
	} else if (!same) {
		fprintf(stderr,
		        "rd-settings-doc: %s: the option list differs from "
		        "daemon/config/rd_settings.c; "
		        "run rd-settings-doc --update %s\n",
		        path, dir);
	}
	free(gen);
	free(text);
	return rc;
}

static int blank_or_off(const char *def)
{
	return !*def || !strcmp(def, "0") || !strcmp(def, "no");
}

/* 0 the example agrees with the table, 1 not (each difference named), 2 error */
static int example(const char *path)
{
	FILE *f = fopen(path, "r");
	if (!f) {
		fprintf(stderr, "rd-settings-doc: %s: cannot read\n", path);
		return 2;
	}
	char line[4096];
	int in_daemon = 0, lineno = 0, rc = 0, seen[RD_S_COUNT_] = {0};
	while (fgets(line, sizeof line, f)) {
		lineno++;
		line[strcspn(line, "\r\n")] = 0;
		/* a section, or a commented one (the example's are) */
		if (line[0] == '[' || (line[0] == '#' && line[1] == '[')) {
			in_daemon = !strncmp(line, "[daemon]", 8);
			continue;
		}
		if (!in_daemon)
			continue;
		const int commented = line[0] == '#';
		char key[128], value[1024];
		/* "key = value" or "#key = value" (no blank after '#': prose is
		 * "# text") */
		if (sscanf(line + commented, "%127[a-z_] = %1023[^\n]", key, value) != 2)
			continue;
		int id = rd_setting_by_key(key);
		if (id < 0) {
			fprintf(stderr, "rd-settings-doc: %s:%d: [daemon] %s is not a setting\n",
			        path, lineno, key);
			rc = 1;
			continue;
		}
		seen[id] = 1;
		const char *def = rd_settings[id].def ? rd_settings[id].def : "";
		if (commented ? !blank_or_off(def) : strcmp(value, def)) {
			fprintf(stderr,
			        "rd-settings-doc: %s:%d: %s%s = %s, but the default is '%s' "
			        "(daemon/config/rd_settings.c)\n",
			        path, lineno, commented ? "#" : "", key, value, def);
			rc = 1;
		}
	}
	fclose(f);
	for (int i = 0; i < RD_S_COUNT_; i++)
		if (rd_settings[i].key && !seen[i]) {
			fprintf(stderr, "rd-settings-doc: %s: [daemon] does not show %s\n", path,
			        rd_settings[i].key);
			rc = 1;
		}
	return rc;
}

int main(int argc, char **argv)
{
	if (argc == 2 && (!strcmp(argv[1], "8") || !strcmp(argv[1], "5"))) {
		rd_settings_man(stdout, atoi(argv[1]));
		return 0;
	}
	const int update = argc == 3 && !strcmp(argv[1], "--update");
	const int check = (argc == 3 || argc == 4) && !strcmp(argv[1], "--check");
	if (!update && !check) {
		fprintf(stderr,
		        "usage: rd-settings-doc --check DIR [EXAMPLE] | --update DIR | 8 | 5\n");
		return 2;
	}
	int a = page(argv[2], "retargetd.8", 8, update);
	int b = page(argv[2], "retargetd.conf.5", 5, update);
	int c = check && argc == 4 ? example(argv[3]) : 0;
	if (a == 2 || b == 2 || c == 2)
		return 2;
	return update ? 0 : (a || b || c);
}
