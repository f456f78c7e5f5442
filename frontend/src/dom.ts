// Looking up the dashboard's elements by their stable ids (index.html; used by tests/browser).

/** The element with ``id``; throws when index.html lacks it (a wiring error, not a runtime condition). */
export function byId<T extends HTMLElement = HTMLElement>(id: string): T {
  const e = document.getElementById(id);
  if (!e) throw new Error(`dashboard element #${id} is missing`);
  return e as T;
}
